"""Interrupted work loses nothing; bad input gets one line, never a wrong number.

Kill-and-resume drills for ``collect`` (kills simulated by raising after N committed batches, or
inside the final write) and ``train-dynamics`` (stopped after a few epochs, or killed inside an
epoch), each compared with an uninterrupted run; leftovers of a killed write; the run lock (a
second run refused, a stale lock taken over); ``--resume`` on an empty folder; and every
user-facing error path of the two commands (exit code 2, one line on stderr, no traceback).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_stl.cli import main
from torchrl_stl.data import collected as D
from torchrl_stl.recipes import collection as C
from torchrl_stl.recipes import dynamics_training as TD
from torchrl_stl.runs import LOCK_NAME, RunLock, RunLockError

CFG = C.CollectConfig(transitions=48, horizon=3, num_envs=4, tau=5)  # 16 episodes in 4 batches
CLI_CFG = ["--transitions", "48", "--horizon", "3", "--num-envs", "4", "--tau", "5"]
TINY = TD.DynamicsTrainConfig(hidden=(16, 16), batch_size=16, max_epochs=6, patience=6, threads=1)


class Killed(BaseException):
    """Stands for SIGKILL: nothing catches it."""


def _equal(a, b) -> bool:
    """Two TensorDicts hold the same keys and bit-identical values."""
    keys = sorted(a.keys(True, True), key=str)
    return keys == sorted(b.keys(True, True), key=str) and all(torch.equal(a[k], b[k]) for k in keys)


def _same_dataset(d1, d2) -> bool:
    t1, e1, m1 = C.load_dataset(d1)
    t2, e2, m2 = C.load_dataset(d2)
    return _equal(t1, t2) and _equal(e1, e2) and (m1["transitions"], m1["episodes"]) == (m2["transitions"],
                                                                                       m2["episodes"])


def _one_line_error(capsys, rc, *needles) -> str:
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchrl-stl: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _kill_after_commits(monkeypatch, n: int) -> None:
    real = C._commit_batch
    count = {"n": 0}

    def commit(*args, **kwargs):
        real(*args, **kwargs)
        count["n"] += 1
        if count["n"] == n:
            raise Killed

    monkeypatch.setattr(C, "_commit_batch", commit)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """One call of CFG, and two calls (an extension), run without interruption."""
    root = tmp_path_factory.mktemp("ref")
    C.collect(CFG, root / "one", progress=False)
    C.collect(CFG, root / "two", progress=False)
    C.collect(CFG, root / "two", progress=False)
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A tiny dataset for train-dynamics (32 episodes of 3 steps)."""
    d = tmp_path_factory.mktemp("data") / "d"
    C.collect(dataclasses.replace(CFG, transitions=96, num_envs=8), d, progress=False)
    return d


# ----- collect: kill and resume -------------------------------------------------------------------
def test_collect_killed_after_two_batches_resumes_to_the_same_dataset(tmp_path, monkeypatch, uninterrupted):
    out = tmp_path / "d"
    _kill_after_commits(monkeypatch, 2)
    with pytest.raises(Killed):
        C.collect(CFG, out, progress=False)
    monkeypatch.undo()
    prog = json.loads((out / D.PROGRESS).read_text())
    assert prog["batches_done"] == 2 and prog["episodes_done"] == 8 and prog["batches"] == 4
    assert sorted(p.name for p in (out / D.PARTS).iterdir()) == ["b00000", "b00001"]
    assert not (out / "meta.json").exists() and not (out / LOCK_NAME).exists()
    with pytest.raises(FileNotFoundError, match="--resume"):
        C.load_dataset(out)
    with pytest.raises(ValueError, match="interrupted collection"):  # no silent restart over committed work
        C.collect(CFG, out, progress=False)
    (out / D.PARTS / "b00002.tmp").mkdir()  # a kill while writing batch 2
    notes = []
    meta = C.collect(CFG, out, resume=True, progress=False, note=notes.append)
    assert any("removed" in n and "uncommitted" in n for n in notes)
    assert any("resuming" in n and "8 of 16 episodes" in n for n in notes)
    assert meta["this_run"]["added_transitions"] == 24 and meta["calls"][-1]["sessions"] == 2
    assert meta["calls"][-1]["added_transitions"] == 48 and len(meta["calls"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["episodes", "meta.json", "transitions"]
    assert _same_dataset(out, uninterrupted / "one")


def test_collect_killed_while_extending_keeps_the_old_data_and_resumes(tmp_path, monkeypatch, uninterrupted):
    out = tmp_path / "d"
    C.collect(CFG, out, progress=False)
    _kill_after_commits(monkeypatch, 1)
    with pytest.raises(Killed):
        C.collect(CFG, out, progress=False)
    monkeypatch.undo()
    trans, eps, meta = C.load_dataset(out)  # readers see the complete first call only
    assert trans.shape == (48,) and eps.shape == (16,) and len(meta["calls"]) == 1
    C.collect(CFG, out, resume=True, progress=False, note=lambda m: None)
    assert _same_dataset(out, uninterrupted / "two")
    assert len(json.loads((out / "meta.json").read_text())["calls"]) == 2


@pytest.mark.parametrize("kill_at", ["episodes_write", "after_meta"])
def test_collect_killed_inside_the_final_write(tmp_path, monkeypatch, uninterrupted, kill_at):
    out = tmp_path / "d"
    C.collect(CFG, out, progress=False)
    if kill_at == "episodes_write":  # transitions already swapped in (longer than meta says), episodes half-built
        real = D.write_buffer

        def write(path, data):
            if path.name == "episodes":
                (path.with_name("episodes.tmp_scratch")).mkdir()
                (path.with_name("episodes.tmp_scratch") / "vfs.memmap").write_bytes(b"\0" * 64)
                raise Killed
            real(path, data)

        monkeypatch.setattr(D, "write_buffer", write)
    else:  # meta.json written, the marker and the parts not yet removed
        real = D.write_json

        def write_json(path, payload):
            real(path, payload)
            if path.name == "meta.json":
                raise Killed

        monkeypatch.setattr(D, "write_json", write_json)
    with pytest.raises(Killed):
        C.collect(CFG, out, progress=False)
    monkeypatch.undo()
    trans, eps, meta = C.load_dataset(out)
    assert trans.shape[0] == meta["transitions"] and eps.shape[0] == meta["episodes"]
    notes = []
    C.collect(CFG, out, resume=True, progress=False, note=notes.append)
    cleaned = [n for n in notes if n.startswith("cleaned up")]
    assert len(cleaned) == 1
    assert ("episodes.tmp_scratch/" if kill_at == "episodes_write" else "progress.json, parts/") in cleaned[0]
    assert _same_dataset(out, uninterrupted / "two")
    assert len(json.loads((out / "meta.json").read_text())["calls"]) == 2  # the call is counted once
    assert not (out / D.PARTS).exists() and not (out / D.PROGRESS).exists()
    assert not any(p.name.endswith((".tmp", ".tmp_scratch", ".old")) for p in out.iterdir())


def test_leftover_scratch_of_a_killed_write_is_cleaned_with_a_note(tmp_path, capsys):
    """The reported defect: transitions.tmp_scratch/ made every later collect crash at the end."""
    out = tmp_path / "d"
    assert main(["collect", "--out", str(out), *CLI_CFG]) == 0
    for name in ("transitions.tmp_scratch", "transitions.tmp", "episodes.tmp_scratch"):
        (out / name).mkdir()
        (out / name / "vfs.memmap").write_bytes(b"\0" * 64)
    capsys.readouterr()
    assert main(["collect", "--out", str(out), *CLI_CFG]) == 0
    captured = capsys.readouterr()
    notes = [line for line in captured.err.splitlines() if "cleaned up" in line]
    assert len(notes) == 1 and "transitions.tmp_scratch" in notes[0] and str(out) in notes[0]
    assert "96 transitions" in captured.out
    assert sorted(p.name for p in out.iterdir()) == ["episodes", "meta.json", "transitions"]


def test_half_swapped_buffer_is_read_and_restored(tmp_path, uninterrupted):
    out = tmp_path / "d"
    C.collect(CFG, out, progress=False)
    (out / "transitions").replace(out / "transitions.old")  # killed between the two renames of a swap
    (out / "transitions.tmp").mkdir()
    assert _same_dataset(out, uninterrupted / "one")
    notes = []
    meta = C.collect(CFG, out, resume=True, progress=False, note=notes.append)
    assert meta["this_run"]["nothing_to_do"]
    assert any("restored the previous transitions" in n for n in notes)
    assert (out / "transitions").is_dir() and not (out / "transitions.old").exists()
    assert _same_dataset(out, uninterrupted / "one")


def test_cli_resume_takes_the_interrupted_call_s_settings(tmp_path, monkeypatch, capsys, uninterrupted):
    out = tmp_path / "d"
    _kill_after_commits(monkeypatch, 3)
    with pytest.raises(Killed):
        main(["collect", "--out", str(out), *CLI_CFG])
    monkeypatch.undo()
    capsys.readouterr()
    rc = main(["collect", "--out", str(out), *CLI_CFG])
    _one_line_error(capsys, rc, "interrupted collection", "12 of 16 episodes", "--resume")
    rc = main(["collect", "--resume", "--out", str(out), "--seed", "7"])
    _one_line_error(capsys, rc, "seed=7", "recorded 0")
    assert main(["collect", "--resume", "--out", str(out)]) == 0  # no options: the recorded ones
    captured = capsys.readouterr()
    assert "resuming the collection" in captured.err and "12 of 16 episodes" in captured.err
    assert "added 48 transitions" in captured.out and "this run: 12" in captured.out
    assert _same_dataset(out, uninterrupted / "one")
    assert main(["collect", "--resume", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "nothing to collect" in captured.err and "(unchanged)" in captured.out


# ----- starts fresh -------------------------------------------------------------------------------
def test_resume_on_an_empty_folder_says_it_starts_fresh(tmp_path, capsys, dataset, uninterrupted):
    out = tmp_path / "new"
    assert main(["collect", "--resume", "--out", str(out), *CLI_CFG]) == 0
    err = capsys.readouterr().err
    assert [line for line in err.splitlines() if "starting fresh" in line] == [
        f"torchrl-stl: --resume: no collection to resume in {out} (empty); starting fresh"]
    assert _same_dataset(out, uninterrupted / "one")
    model = tmp_path / "model"
    model.mkdir()
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({**dataclasses.asdict(TINY), "max_epochs": 2}))
    assert main(["train-dynamics", "--resume", "--data", str(dataset), "--out", str(model), "--config", str(cfg)]) == 0
    err = capsys.readouterr().err
    assert f"torchrl-stl: --resume: no checkpoint in {model}; starting fresh" in err.splitlines()
    assert (model / "dynamics.pt").exists() and (model / TD.CHECKPOINT).exists()


# ----- train-dynamics: stop / kill and resume ------------------------------------------------------
def _weights(folder):
    return torch.load(Path(folder) / "dynamics.pt", weights_only=True)["state_dict"]


def _history(folder):
    return json.loads((Path(folder) / "history.json").read_text())


@pytest.fixture(scope="module")
def trained(tmp_path_factory, dataset):
    out = tmp_path_factory.mktemp("dyn") / "ref"
    metrics = TD.train_dynamics(TINY, dataset, out, progress=False)
    return out, metrics


def _assert_same_model(a, b, ma, mb):
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert _history(a) == _history(b)
    drop = lambda m: {k: v for k, v in m.items() if k != "train_wall_s"}  # noqa: E731
    assert drop(ma) == drop(mb)


def test_train_dynamics_stopped_and_resumed_is_bit_identical(tmp_path, dataset, trained):
    out = tmp_path / "m"
    paused = TD.train_dynamics(dataclasses.replace(TINY, stop_after_epochs=3), dataset, out, progress=False)
    assert paused["paused"] and paused["epochs_run"] == 3
    assert (out / TD.CHECKPOINT).exists() and not (out / "dynamics.pt").exists()
    ck = torch.load(out / TD.CHECKPOINT, weights_only=True)
    assert ck["state"]["epoch"] == 3 and {"model", "optim", "sched", "rng", "config", "data"} <= set(ck)
    assert {"torch", "minibatch"} == set(ck["rng"]) and ck["state"]["best_state"] is not None
    notes = []
    metrics = TD.train_dynamics(TINY, dataset, out, resume=True, progress=False, note=notes.append)
    assert any("resuming the training" in n and "after epoch 3" in n for n in notes)
    _assert_same_model(out, trained[0], metrics, trained[1])
    # resuming a finished run trains nothing and gives the same model again
    again = TD.train_dynamics(TINY, dataset, out, resume=True, progress=False, note=notes.append)
    _assert_same_model(out, trained[0], again, trained[1])


def test_train_dynamics_killed_inside_an_epoch_resumes_bit_identical(tmp_path, dataset, trained, monkeypatch):
    out = tmp_path / "m"
    real = torch.optim.AdamW.step
    steps = {"n": 0}

    def step(self, *args, **kwargs):
        steps["n"] += 1
        if steps["n"] == 6 * 2 + 3:  # six minibatches per epoch (87 training transitions): a kill in epoch 3
            raise Killed
        return real(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", step)
    with pytest.raises(Killed):
        TD.train_dynamics(dataclasses.replace(TINY, checkpoint_every=2), dataset, out, progress=False)
    monkeypatch.undo()
    assert torch.load(out / TD.CHECKPOINT, weights_only=True)["state"]["epoch"] == 2
    assert not (out / (TD.CHECKPOINT + ".tmp")).exists() and not (out / LOCK_NAME).exists()
    metrics = TD.train_dynamics(TINY, dataset, out, resume=True, progress=False, note=lambda m: None)
    _assert_same_model(out, trained[0], metrics, trained[1])


def test_train_dynamics_resume_refuses_other_settings_or_data(tmp_path, dataset, capsys):
    out = tmp_path / "m"
    TD.train_dynamics(dataclasses.replace(TINY, stop_after_epochs=1), dataset, out, progress=False)
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps(dataclasses.asdict(TINY)))
    base = ["train-dynamics", "--resume", "--data", str(dataset), "--out", str(out), "--config", str(cfg)]
    _one_line_error(capsys, main([*base, "--hidden", "8,8"]), "hidden=(8, 8)", "checkpoint (16, 16)")
    _one_line_error(capsys, main([*base, "--seed", "3"]), "seed=3")
    other = tmp_path / "other"
    C.collect(dataclasses.replace(CFG, transitions=96, num_envs=8, seed=5), other, progress=False)
    rc = main(["train-dynamics", "--resume", "--data", str(other), "--out", str(out), "--config", str(cfg)])
    _one_line_error(capsys, rc, "other data")
    (out / TD.CHECKPOINT).write_bytes(b"not a checkpoint")
    _one_line_error(capsys, main(base), "not a readable checkpoint")


# ----- the lock -----------------------------------------------------------------------------------
_HOLDER = """
import sys, time
from torchrl_stl.runs import RunLock
lock = RunLock(sys.argv[1], command="holder").acquire()
print("held", flush=True)
time.sleep(120)
"""


def _hold(folder: Path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_run_on_a_locked_folder_is_refused_and_a_stale_lock_taken_over(tmp_path, capsys, dataset):
    out, model = tmp_path / "d", tmp_path / "m"
    holders = [_hold(out), _hold(model)]
    try:
        rc = main(["collect", "--out", str(out), *CLI_CFG])
        _one_line_error(capsys, rc, str(out), f"PID {holders[0].pid}", "in use")
        rc = main(["train-dynamics", "--data", str(dataset), "--out", str(model), "--max-epochs", "1"])
        _one_line_error(capsys, rc, str(model), f"PID {holders[1].pid}", "in use")
        with pytest.raises(RunLockError, match=f"PID {holders[0].pid}"):
            C.collect(CFG, out, progress=False)
    finally:
        for p in holders:
            p.kill()  # like SIGKILL: the lock files stay behind, naming dead PIDs
            p.wait()
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == holders[0].pid
    assert main(["collect", "--out", str(out), *CLI_CFG]) == 0
    err = capsys.readouterr().err
    stale = [line for line in err.splitlines() if "stale lock" in line]
    assert len(stale) == 1 and str(out) in stale[0] and f"PID {holders[0].pid}" in stale[0]
    assert not (out / LOCK_NAME).exists()
    notes = []
    TD.train_dynamics(dataclasses.replace(TINY, max_epochs=1), dataset, model, progress=False, note=notes.append)
    assert any("stale lock" in n and f"PID {holders[1].pid}" in n for n in notes)


def test_run_lock_in_one_process():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        with RunLock(d, command="a") as lock:
            assert lock.held and json.loads((Path(d) / LOCK_NAME).read_text())["pid"] == os.getpid()
            with pytest.raises(RunLockError, match=f"{d} is in use by another run \\(PID {os.getpid()}"):
                RunLock(d).acquire()
        assert not (Path(d) / LOCK_NAME).exists()
        with RunLock(d), RunLock(Path(d) / "sub"):  # other folders are independent
            pass


# ----- one-line errors ----------------------------------------------------------------------------
def test_collect_error_paths_are_one_line(tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("x")
    _one_line_error(capsys, main(["collect", "--out", str(afile), *CLI_CFG]), "not a folder")
    _one_line_error(capsys, main(["collect", "--out", str(tmp_path / "a"), "--transitions", "0"]), "--transitions", ">= 1")
    out = tmp_path / "d"
    assert main(["collect", "--out", str(out), *CLI_CFG]) == 0
    capsys.readouterr()
    _one_line_error(capsys, main(["collect", "--out", str(out), "--transitions", "8", "--horizon", "2", "--tau", "5"]),
                    "horizon 3")
    (out / D.PROGRESS).write_text("{not json")
    _one_line_error(capsys, main(["collect", "--resume", "--out", str(out)]), "not valid JSON")
    _one_line_error(capsys, main(["collect", "--out", str(out), *CLI_CFG]), "not valid JSON")
    (out / D.PROGRESS).write_text("[]")
    _one_line_error(capsys, main(["collect", "--out", str(out), *CLI_CFG]), "not a commit marker")


def test_train_dynamics_error_paths_are_one_line(tmp_path, capsys, dataset):
    m = ["--out", str(tmp_path / "m")]
    _one_line_error(capsys, main(["train-dynamics", "--data", str(tmp_path / "none"), *m]), "no collected dataset")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), *m, "--config", str(bad)]), "not valid JSON")
    bad.write_text(json.dumps({"hiden": [8]}))
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), *m, "--config", str(bad)]), "hiden")
    bad.write_text(json.dumps([1]))
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), *m, "--config", str(bad)]), "JSON object")
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), *m, "--config", str(tmp_path / "no.json")]),
                    "cannot read")
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), *m, "--hidden", "a,b"]), "--hidden")
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), *m, "--max-epochs", "0"]),
                    "--max-epochs", ">= 1")
    afile = tmp_path / "file"
    afile.write_text("x")
    _one_line_error(capsys, main(["train-dynamics", "--data", str(dataset), "--out", str(afile)]), "not a folder")
    assert not (tmp_path / "m").exists()
    # an interrupted collection is not a dataset yet
    half = tmp_path / "half"
    half.mkdir()
    (half / D.PROGRESS).write_text(json.dumps({"config": {"horizon": 3}, "batches_done": 1, "episodes_done": 4,
                                               "episodes": 16}))
    _one_line_error(capsys, main(["train-dynamics", "--data", str(half), *m]), "interrupted", "--resume")


# ----- a real SIGKILL -----------------------------------------------------------------------------
_SIGKILL_AFTER = """
import os, signal, sys
import torch
from torchrl_stl.recipes import collection as C
from torchrl_stl.recipes import dynamics_training as TD
what, n, folder = sys.argv[1], int(sys.argv[2]), sys.argv[3]
count = [0]
def die():
    count[0] += 1
    if count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)
if what == "collect":
    real = C._commit_batch
    def commit(*a, **k):
        real(*a, **k)
        die()
    C._commit_batch = commit
    C.collect(C.CollectConfig(transitions=48, horizon=3, num_envs=4, tau=5), folder, progress=False)
else:
    real = torch.optim.AdamW.step
    def step(self, *a, **k):
        die()
        return real(self, *a, **k)
    torch.optim.AdamW.step = step
    TD.train_dynamics(TD.DynamicsTrainConfig(hidden=(16, 16), batch_size=16, max_epochs=6, patience=6, threads=1),
                      sys.argv[4], folder, progress=False)
"""


def test_sigkilled_runs_resume_to_the_same_results(tmp_path, uninterrupted, dataset, trained):
    """SIGKILL (no finally, no cleanup): the lock stays behind, the resumed results are the same."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = tmp_path / "d"
    p = subprocess.run([sys.executable, "-c", _SIGKILL_AFTER, "collect", "3", str(out)], env=env)
    assert p.returncode == -9 and (out / LOCK_NAME).exists()
    assert json.loads((out / D.PROGRESS).read_text())["batches_done"] == 3
    notes = []
    C.collect(CFG, out, resume=True, progress=False, note=notes.append)
    assert any("stale lock" in n for n in notes) and _same_dataset(out, uninterrupted / "one")
    model = tmp_path / "m"
    p = subprocess.run([sys.executable, "-c", _SIGKILL_AFTER, "train", str(6 * 4 + 2), str(model), str(dataset)],
                       env=env)
    assert p.returncode == -9 and torch.load(model / TD.CHECKPOINT, weights_only=True)["state"]["epoch"] == 4
    metrics = TD.train_dynamics(TINY, dataset, model, resume=True, progress=False, note=notes.append)
    _assert_same_model(model, trained[0], metrics, trained[1])


# ----- train-skills (PPO): a killed run resumes bit for bit --------------------------------------------------------
def _ppo_cfg():
    from torchrl_stl.recipes.skill_training import SkillTrainConfig

    # 16 envs x 8 steps, episodes of at most 20 steps: resets (and their draws) happen inside the run
    return SkillTrainConfig(num_envs=16, rollout=8, total_frames=6 * 128, minibatch=64, epochs=2, hidden=(16, 16),
                            max_steps=20, eval_every=0, eval_episodes=4, eval_max_steps=20, checkpoint_every=2,
                            threads=1, logger="csv")


def _logs(run: Path) -> dict:
    folder = run / "logs" / "skills" / "scalars"
    return {p.name: p.read_text() for p in sorted(folder.glob("*.csv")) if p.name != "wall_s.csv"}


def test_train_skills_killed_between_checkpoints_resumes_bit_identical(tmp_path, monkeypatch):
    """Killed in batch 6 (checkpoint at batch 4, batch 5 already logged): the resumed run's weights,
    history and logs equal the uninterrupted run's; the rows batch 5 wrote before the kill are trimmed."""
    from torchrl_stl.recipes import skill_training as TS

    whole = TS.train_skills(_ppo_cfg(), tmp_path / "whole", progress=False)
    real, calls = TS.ppo_epochs, {"n": 0}

    def killing(*a, **k):
        calls["n"] += 1
        if calls["n"] == 6:
            raise Killed
        return real(*a, **k)

    monkeypatch.setattr(TS, "ppo_epochs", killing)
    with pytest.raises(Killed):
        TS.train_skills(_ppo_cfg(), tmp_path / "killed", progress=False)
    (tmp_path / "killed" / LOCK_NAME).unlink(missing_ok=True)  # a SIGKILL would leave a stale lock
    ck = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)
    assert ck["state"]["batch"] == 4
    assert "640.0" in (tmp_path / "killed" / "logs" / "skills" / "scalars" / "frames.csv").read_text()  # batch 5
    monkeypatch.setattr(TS, "ppo_epochs", real)
    resumed = TS.train_skills(_ppo_cfg(), tmp_path / "killed", resume=True, progress=False)

    def drop_time(row):
        return {k: v for k, v in row.items() if k != "wall_s"}

    assert drop_time(resumed) == drop_time(whole)
    a = torch.load(tmp_path / "whole" / "skills" / "skills.pt", weights_only=False)
    b = torch.load(tmp_path / "killed" / "skills" / "skills.pt", weights_only=False)
    sa, sb = a["state_dict"], b["state_dict"]
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert _logs(tmp_path / "killed") == _logs(tmp_path / "whole")


def test_trim_logs_keeps_rows_up_to_the_step(tmp_path):
    from torchrl_stl.recipes.skill_training import SkillTrainConfig
    from torchrl_stl.recipes.training import SkillTrainingRun

    run = SkillTrainingRun(tmp_path, SkillTrainConfig(logger="csv"), None, parts={}, generators={}, state={},
                           recipe="r", command="c")
    folder = tmp_path / "logs" / "skills" / "scalars"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "loss.csv").write_text("128,0.5\n256,0.4\n384,0.3\n")
    (folder / "odd.csv").write_text("step,value\n128,1.0\n")
    assert run.trim_logs(256) == 1
    assert (folder / "loss.csv").read_text() == "128,0.5\n256,0.4\n"
    assert (folder / "odd.csv").read_text() == "step,value\n128,1.0\n"
    assert run.trim_logs(0) == 3
