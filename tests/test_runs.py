"""The run-folder module: atomic writes, folder swaps, the lock, checkpoints, resume and manifests.

The references are independent of :mod:`torchrl_stl.runs`: ``os.listdir`` for leftovers,
``hashlib`` on the file bytes for the manifest's digests, ``torch.load`` for checkpoints, a child
process for a live lock holder.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_stl import __version__
from torchrl_stl.errors import OptionError, UserError
from torchrl_stl.runs import (
    LOCK_NAME,
    RunFolder,
    RunLock,
    RunLockError,
    atomic_folder,
    atomic_save,
    atomic_write,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    pid_alive,
    readable_folder,
    resume_mismatch,
    swap_folder,
    write_manifest,
)


class Boom(Exception):
    pass


# ----- atomic writes ----------------------------------------------------------------------------
@pytest.mark.parametrize("write", [
    lambda p: atomic_write_bytes(p, b"new"),
    lambda p: atomic_write_text(p, "new"),
    lambda p: atomic_write_json(p, {"new": 1}),
    lambda p: atomic_save({"new": torch.ones(2)}, p),
])
def test_each_writer_replaces_the_file_and_leaves_no_temp_file(tmp_path, write):
    path = tmp_path / "f"
    path.write_bytes(b"old")
    write(path)
    assert path.read_bytes() != b"old"
    assert os.listdir(tmp_path) == ["f"]


def test_a_writer_that_raises_leaves_the_old_file_and_no_temp_file(tmp_path):
    path = tmp_path / "f.json"
    path.write_text('{"old": true}')
    with pytest.raises(Boom), atomic_write(path) as tmp:
        tmp.write_text("half a fi")
        raise Boom
    assert path.read_text() == '{"old": true}'
    assert os.listdir(tmp_path) == ["f.json"]


def test_a_failing_payload_leaves_the_old_file(tmp_path):
    path = tmp_path / "f.json"
    path.write_text("[1]\n")
    with pytest.raises(TypeError):
        atomic_write_json(path, {"x": object()})  # not JSON: raises while writing
    assert path.read_text() == "[1]\n" and os.listdir(tmp_path) == ["f.json"]


@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="no /dev/null")
def test_a_device_is_written_in_place():
    atomic_write_json("/dev/null", {"a": 1})
    assert not os.path.isfile("/dev/null") and not os.path.exists("/dev/null.tmp")


def test_json_is_indented_with_a_final_newline(tmp_path):
    path = atomic_write_json(tmp_path / "a.json", {"a": [1, 2], "p": Path("x")}, default=str)
    assert path.read_text() == json.dumps({"a": [1, 2], "p": "x"}, indent=2) + "\n"
    assert atomic_write_json(tmp_path / "b.json", [1, 2], indent=None).read_text() == "[1, 2]\n"


def test_atomic_folder_replaces_a_folder_or_keeps_it(tmp_path):
    final = tmp_path / "d"
    final.mkdir()
    (final / "old.txt").write_text("old")
    with pytest.raises(Boom), atomic_folder(final) as tmp:
        tmp.mkdir()
        (tmp / "half").write_text("x")
        raise Boom
    assert sorted(os.listdir(tmp_path)) == ["d"] and os.listdir(final) == ["old.txt"]
    with atomic_folder(final) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
    assert sorted(os.listdir(tmp_path)) == ["d"] and os.listdir(final) == ["new.txt"]


def test_swap_folder_keeps_a_readable_copy_throughout(tmp_path):
    def complete(p):
        return (p / "done").exists()

    path, new = tmp_path / "buf", tmp_path / "buf.new"
    for d, text in ((path, "one"), (new, "two")):
        d.mkdir()
        (d / "done").write_text(text)
    swap_folder(new, path, complete=complete)
    assert sorted(os.listdir(tmp_path)) == ["buf"] and (path / "done").read_text() == "two"
    # a kill between the two renames leaves only the .old copy: it is what is read
    path.rename(tmp_path / "buf.old")
    assert readable_folder(path, complete=complete) == tmp_path / "buf.old"


# ----- checkpoints and resume -------------------------------------------------------------------
def test_checkpoint_round_trip(tmp_path):
    payload = {"model": {"w": torch.arange(6.0).reshape(2, 3)}, "state": {"epoch": 3}, "rng": torch.get_rng_state()}
    with RunFolder(tmp_path / "run", command="test") as run:
        assert not run.has_checkpoint()
        run.save_checkpoint(payload)
        back = run.load_checkpoint(UserError, keys=("model", "state"))
    raw = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    for ck in (back, raw):
        assert torch.equal(ck["model"]["w"], payload["model"]["w"]) and ck["state"] == {"epoch": 3}
        assert torch.equal(ck["rng"], payload["rng"])
    assert sorted(os.listdir(tmp_path / "run")) == ["checkpoint.pt"]  # the lock is gone, no temp file


def test_a_truncated_checkpoint_is_one_line(tmp_path):
    with RunFolder(tmp_path, command="test") as run:
        run.save_checkpoint({"a": 1})
        run.checkpoint_path.write_bytes(run.checkpoint_path.read_bytes()[:20])
        with pytest.raises(UserError, match="checkpoint.pt: not a readable checkpoint"):
            run.load_checkpoint(UserError)


def test_resume_or_fresh_notes(tmp_path):
    notes = []
    with RunFolder(tmp_path / "run", command="test", note=notes.append) as run:
        assert run.resume_or_fresh(True, lambda p: pytest.fail("nothing to load")) is None
        run.save_checkpoint({"a": 1})
        assert run.resume_or_fresh(False, lambda p: pytest.fail("not asked to resume")) is None
        assert run.resume_or_fresh(True, lambda p: torch.load(p)) == {"a": 1}
    out = tmp_path / "run"
    assert notes == [f"--resume: no checkpoint in {out}; starting fresh",
                     f"{out} holds a checkpoint; training from scratch (pass --resume to continue it)"]


def test_resume_mismatch_names_each_differing_field(tmp_path):
    saved = {"hidden": [16, 16], "lr": 1e-3, "seed": 0, "budget": 10}
    now = {"hidden": (8, 8), "lr": 1e-3, "seed": 3, "budget": 99}
    assert resume_mismatch(saved, now, ("hidden", "lr", "seed")) == ["hidden=(8, 8) (checkpoint (16, 16))",
                                                                     "seed=3 (checkpoint 0)"]
    assert resume_mismatch(saved, {**now, "hidden": (16, 16), "seed": 0}, ("hidden", "lr", "seed")) == []
    run = RunFolder(tmp_path, command="test")
    with pytest.raises(OptionError) as e:
        run.mismatch_error(OptionError, saved, now, ("hidden", "lr", "seed"))
    assert str(e.value) == (f"--resume: {tmp_path / 'checkpoint.pt'} was trained with other settings: "
                            "hidden=(8, 8) (checkpoint (16, 16)), seed=3 (checkpoint 0); resume with its settings "
                            "or train into another --out")
    run.mismatch_error(OptionError, saved, saved, ("hidden", "lr", "seed"))  # all equal: no error


def test_a_run_folder_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OptionError, match="not a folder"), RunFolder(tmp_path / "f", command="test"):
        pass


# ----- the lock ---------------------------------------------------------------------------------
_HOLDER = """
import sys, time
from torchrl_stl.runs import RunLock
RunLock(sys.argv[1], command="holder").acquire()
print("held", flush=True)
time.sleep(120)
"""


def test_a_lock_held_by_a_live_process_is_refused(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == "held"
        assert pid_alive(p.pid)
        with pytest.raises(RunLockError, match=f"in use by another run \\(PID {p.pid}, `holder`"):
            RunFolder(tmp_path, command="second").__enter__()
    finally:
        p.kill()
        p.wait()
    assert not pid_alive(p.pid)
    notes = []
    with RunLock(tmp_path, command="third", note=notes.append):  # the dead holder's file is stale
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    assert len(notes) == 1 and f"took over a stale lock in {tmp_path}" in notes[0] and f"PID {p.pid}" in notes[0]
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_stale_lock_file_is_taken_over_with_a_note(tmp_path):
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 2**22 + 12345, "command": "gone"}) + "\n")
    notes = []
    with RunFolder(tmp_path, command="test", note=notes.append):
        pass
    assert notes == [f"took over a stale lock in {tmp_path} (its holder, PID {2**22 + 12345}, `gone`, is gone)"]
    assert os.listdir(tmp_path) == []


# ----- manifests --------------------------------------------------------------------------------
def test_the_manifest_digests_match_the_files(tmp_path):
    (tmp_path / "weights.pt").write_bytes(b"\x00\x01weights")
    torch.save({"w": torch.ones(3)}, tmp_path / "more.pt")
    man = write_manifest(tmp_path / "manifest.json", {"config": {"a": 1}, "path": Path("p")},
                         artifacts=["weights.pt", tmp_path / "more.pt", "missing.pt"])
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == json.loads(json.dumps(man, default=str))
    assert on_disk["config"] == {"a": 1} and on_disk["path"] == "p" and on_disk["package_version"] == __version__
    assert "git_commit" in on_disk
    assert on_disk["sha256"] == {name: hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
                                 for name in ("weights.pt", "more.pt")}
    assert sorted(os.listdir(tmp_path)) == ["manifest.json", "more.pt", "weights.pt"]


def test_a_given_git_commit_is_kept(tmp_path):
    man = write_manifest(tmp_path / "m.json", {"git_commit": "abc"})
    assert man["git_commit"] == "abc" and json.loads((tmp_path / "m.json").read_text())["sha256"] == {}


def test_atomic_write_csv_takes_every_key_and_leaves_missing_cells_empty(tmp_path):
    import csv

    from torchrl_stl.runs import atomic_write_csv

    path = atomic_write_csv(tmp_path / "history.csv", [{"b": 1, "a": 2}, {"a": 3, "eval": 0.5}])
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows == [["a", "b", "eval"], ["2", "1", ""], ["3", "", "0.5"]]
    assert os.listdir(tmp_path) == ["history.csv"]
