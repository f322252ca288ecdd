"""The on-disk format of a collected VFS dataset (``torchrl-stl collect --out``), and its commits.

Two on-disk TorchRL replay buffers (memory-mapped) are written under the dataset folder:

* ``transitions``: one entry per high-level step: ``vfs`` ``[k]``, ``action`` (one-hot over the
  options), ``skill`` (the option's index), ``("next", "vfs")`` ``[k]``, ``episode`` (index),
  ``t`` (step);
* ``episodes``: one entry per episode: ``vfs`` ``[H+1, k]``, ``skill`` ``[H]``, ``regions``
  ``[H+1, k]`` (the contract's region signal at the high-level steps) and, where the contract has a
  2-D position, ``position`` ``[H+1, 2]`` (for multi-step evaluation and plots);
* ``meta.json``: what the data is (skills, options, horizon, tau, counts) and one record per call.

Writing as it goes: each batch of episodes is committed as soon as it finishes
(:func:`commit_batch`), so a killed run loses at most the batch in flight. While a call runs, the
folder also holds

* ``progress.json``: the commit marker (written atomically, :func:`~torchrl_stl.runs.atomic_write`):
  the call's resolved config, its seeds, the size of the dataset before it (``base_episodes``,
  ``base_transitions``) and ``batches_done``, the number of committed batches;
* ``parts/b00000/``, ``parts/b00001/``, ...: one memory-mapped TensorDict of episodes per batch
  (written under a temp name, :func:`~torchrl_stl.runs.atomic_folder`, then counted in ``progress.json``);
* ``run.lock``: the :class:`~torchrl_stl.runs.RunLock` of the running process.

When every batch is in, the parts are appended to the two buffers (:func:`finalize`: each buffer
written under a temp name and swapped in through ``<name>.old/``, :func:`~torchrl_stl.runs.swap_folder`),
``meta.json`` is replaced, and ``progress.json`` and ``parts/`` are removed. Leftovers of a killed
write (temp and scratch folders, uncommitted parts) are removed with a one-line note
(:func:`clean_leftovers`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from ..modules.options import OptionSet
from ..runs import (
    TEMP_SUFFIX,
    atomic_folder,
    atomic_write_json,
    old_path,
    readable_folder,
    remove_path,
    swap_folder,
    temp_path,
)

__all__ = ["PROGRESS", "PARTS", "BUFFERS", "write_memmap", "open_buffer", "write_buffer", "buffer_dir",
           "read_progress", "load_dataset", "done_text", "clean_leftovers", "commit_batch", "finalize",
           "write_json", "random_option_episodes", "open_call", "interrupted_collection", "CALL_FIELDS"]

log = logging.getLogger(__name__)

PROGRESS = "progress.json"
PARTS = "parts"
BUFFERS = ("transitions", "episodes")
SCRATCH_SUFFIX = TEMP_SUFFIX + "_scratch"  # a buffer's memmaps while it is built
# the fields of a call that a resumed call must share (``threads`` may differ)
CALL_FIELDS = ("transitions", "horizon", "num_envs", "tau", "seed", "skills", "on_reach", "env")


def write_json(path: Path, payload: dict) -> None:
    """Writes a dataset's JSON file (``meta.json``, ``progress.json``) atomically."""
    atomic_write_json(path, payload, default=str)


def write_memmap(data: TensorDict, final: Path) -> None:
    """Writes ``data`` as a memory-mapped TensorDict at ``final``, replacing what is there: under
    a temp name first, then renamed into place (:func:`~torchrl_stl.runs.atomic_folder`: a killed write
    leaves no half folder at ``final``)."""
    with atomic_folder(final) as tmp:
        data.memmap(prefix=str(tmp))


def _complete(path: Path) -> bool:
    """Whether ``path`` holds a whole dumped buffer."""
    return (path / "buffer_metadata.json").exists()


def buffer_dir(d: Path, name: str) -> Path:
    """``d/name``, or its ``.old`` copy where a killed swap left only that."""
    return readable_folder(d / name, complete=_complete)


def open_buffer(path: Path, batch_size: int = 256):
    """Loads a dumped replay buffer of :func:`~torchrl_stl.recipes.collection.collect` (memory-mapped).

    Args:
        path: the buffer folder (e.g. ``out/transitions``).
        batch_size: the sampling batch size.

    Returns:
        A ``TensorDictReplayBuffer`` over the memory-mapped storage.

    Raises:
        FileNotFoundError: ``path`` holds no dumped buffer.
    """
    path = Path(path)
    if not _complete(path):
        raise FileNotFoundError(f"no replay buffer in {path}")
    size = json.loads((path / "storage" / "meta.json").read_text())["shape"][0]
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(size), batch_size=batch_size)
    rb.loads(str(path))
    rb._batch_size = batch_size  # loads() restores the batch size the buffer was dumped with (none)
    return rb


def write_buffer(path: Path, data: TensorDict) -> None:
    """Writes ``data`` as a dumped memmap replay buffer at ``path``, replacing what is there.

    The buffer is built in ``<name>.tmp_scratch/``, dumped under its temp name, then swapped in
    (the previous one moves to ``<name>.old/`` until the new one is in place), so a kill at any
    point leaves either the previous or the new buffer readable (:func:`buffer_dir`).
    """
    path = Path(path)
    tmp, scratch = temp_path(path), temp_path(path, SCRATCH_SUFFIX)
    for p in (tmp, scratch):  # leftovers of a killed write would make the memmaps "already exist"
        remove_path(p)
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(data.shape[0], scratch_dir=str(scratch)))
    rb.extend(data)
    rb.dumps(str(tmp))
    swap_folder(tmp, path, complete=_complete)
    remove_path(scratch)


def read_progress(d: Path) -> dict | None:
    """The commit marker in ``d`` (``None`` if there is none).

    Raises:
        ValueError: the marker is unreadable or not a commit marker.
    """
    p = d / PROGRESS
    if not p.exists():
        return None
    try:
        prog = json.loads(p.read_text())
    except ValueError:
        raise ValueError(f"{p} is not valid JSON (the commit marker of an interrupted collection); remove "
                         f"{d} or that file to start over") from None
    if not isinstance(prog, dict) or "batches_done" not in prog or "config" not in prog:
        raise ValueError(f"{p} is not a commit marker of `torchrl-stl collect`; remove it to start over")
    return prog


def load_dataset(directory: str | Path) -> tuple[TensorDict, TensorDict, dict]:
    """A collected dataset, as in-memory TensorDicts.

    Only what ``meta.json`` counts is returned: the batches of an interrupted call (see the module
    docstring) are left out, with a warning, until ``collect --resume`` finishes it.

    Args:
        directory: the dataset folder (``collect --out``).

    Returns:
        ``(transitions, episodes, meta)``.

    Raises:
        FileNotFoundError: no (complete) dataset in ``directory``.
    """
    d = Path(directory)
    meta_path = d / "meta.json"
    prog = read_progress(d) if (d / PROGRESS).exists() else None
    if not meta_path.exists():
        if prog is not None:
            raise FileNotFoundError(
                f"no complete dataset in {d}: a collection was interrupted there ({done_text(prog)}); "
                f"finish it with `torchrl-stl collect --resume --out {d}`")
        raise FileNotFoundError(f"no collected dataset in {d} (run `torchrl-stl collect --out {d}`)")
    meta = json.loads(meta_path.read_text())
    trans = open_buffer(buffer_dir(d, "transitions"))[:].exclude("index")
    eps = open_buffer(buffer_dir(d, "episodes"))[:].exclude("index")
    # a killed extension may have swapped in one longer buffer before meta.json: meta's counts rule
    n_tr, n_ep = meta.get("transitions", trans.shape[0]), meta.get("episodes", eps.shape[0])
    if trans.shape[0] < n_tr or eps.shape[0] < n_ep:
        raise FileNotFoundError(f"{d}: the buffers hold fewer rows ({trans.shape[0]} transitions, {eps.shape[0]} "
                                f"episodes) than meta.json counts ({n_tr}, {n_ep}); the dataset is damaged")
    if prog is not None and prog.get("call", 0) >= len(meta.get("calls", [])):
        log.warning("%s: an interrupted collection (%s) is not included; `torchrl-stl collect --resume --out %s` "
                    "finishes it", d, done_text(prog), d)
    return trans[:n_tr].clone(), eps[:n_ep].clone(), meta


def done_text(prog: dict) -> str:
    """How far the call of the commit marker ``prog`` got, in words."""
    H = prog["config"]["horizon"]
    return (f"{prog['episodes_done']} of {prog['episodes']} episodes committed, "
            f"{prog['episodes_done'] * H} of {prog['episodes'] * H} transitions")


def interrupted_collection(directory: str | Path) -> dict | None:
    """The commit marker of an interrupted :func:`~torchrl_stl.recipes.collection.collect` call in ``directory``, if any.

    Args:
        directory: a dataset folder.

    Returns:
        ``None``, or the contents of ``progress.json``: ``config`` (the call's resolved
        :class:`~torchrl_stl.recipes.CollectConfig` fields), ``batches``, ``batches_done``, ``episodes``,
        ``episodes_done`` and the seeds.

    Raises:
        ValueError: the marker is unreadable.
    """
    return read_progress(Path(directory))


# ----- recovery ---------------------------------------------------------------------------------
def clean_leftovers(out: Path, prog: dict | None, note: Callable[[str], None], removed: list[str]) -> None:
    """Removes what a killed write left in ``out`` and restores a buffer that a killed swap left
    only as ``<name>.old/``; one note names all of it (with ``removed``: what the caller removed)."""
    removed, restored = list(removed), []
    for name in BUFFERS:
        path, old = out / name, old_path(out / name)
        if old.exists():
            if not _complete(path) and _complete(old):
                swap_folder(old, path, complete=lambda p: False)
                restored.append(name)
            else:
                remove_path(old)
                removed.append(old.name + "/")
        for p in (temp_path(path), temp_path(path, SCRATCH_SUFFIX)):
            if p.exists() or p.is_symlink():
                remove_path(p)
                removed.append(p.name + "/")
    for p in (temp_path(out / "meta.json"), temp_path(out / PROGRESS)):
        if p.exists():
            p.unlink()
            removed.append(p.name)
    _clean_parts(out, prog, removed)
    if not (out / "meta.json").exists() and prog is None:
        for name in BUFFERS:  # buffers without meta.json: a first call killed while writing them
            if (out / name).exists():
                remove_path(out / name)
                removed.append(name + "/")
    if removed or restored:
        what = []
        if removed:
            what.append("removed " + ", ".join(removed))
        if restored:
            what.append("restored the previous " + " and ".join(restored))
        note(f"cleaned up after a killed write in {out}: {'; '.join(what)}")


def _clean_parts(out: Path, prog: dict | None, removed: list[str]) -> None:
    """Removes the parts no commit marker counts (all of ``parts/`` without a marker)."""
    parts = out / PARTS
    if not parts.is_dir():
        return
    done = prog["batches_done"] if prog is not None else 0
    keep = {f"b{b:05d}" for b in range(done)}
    stray = sorted(p for p in parts.iterdir() if p.name not in keep)
    for p in stray:
        remove_path(p)
    if stray:
        removed.append(f"{len(stray)} uncommitted batch{'es' if len(stray) != 1 else ''} in {PARTS}/")
    if prog is None:
        remove_path(parts)


# ----- calls ------------------------------------------------------------------------------------
def open_call(out: Path, cfg, meta: dict, skills, options, *, resume: bool, existed: bool,
               note: Callable[[str], None]) -> dict | None:
    """The commit marker of the call to run: the interrupted one (with ``resume``) or a new one
    (written to ``progress.json``); ``None`` when ``resume`` finds a complete dataset and nothing
    interrupted. Cleans what killed writes left first.

    Args:
        out: the dataset folder (locked by the caller).
        cfg: the call's resolved :class:`~torchrl_stl.recipes.CollectConfig`.
        meta: the dataset's ``meta.json`` (``{"calls": []}`` for a new one).
        skills, options: what the call collects with.
        resume: finish the interrupted call.
        existed: whether ``out`` held anything before the call (for the note).
        note: receives the one-line notes.

    Raises:
        ValueError: an interrupted call without ``resume``; ``resume`` with other settings, skills
            or options than the interrupted call's; data of other skills, options, horizon or tau.
    """
    prog = read_progress(out)
    finished = []
    if prog is not None and prog.get("call", 0) < len(meta["calls"]):
        prog = None  # killed after meta.json was written: that call is complete, only its marker is left
        (out / PROGRESS).unlink()
        finished.append(PROGRESS)
        if (out / PARTS).exists():
            remove_path(out / PARTS)
            finished.append(f"{PARTS}/")
    clean_leftovers(out, prog, note, finished)
    if prog is not None and not resume:
        raise ValueError(f"{out} holds an interrupted collection ({done_text(prog)}); finish it with "
                         f"`torchrl-stl collect --resume --out {out}`, or collect into another folder")
    if resume and prog is None:
        if "k" in meta:
            note(f"--resume: {out} holds a complete dataset ({meta['transitions']} transitions, "
                 f"{len(meta['calls'])} call(s)) and no interrupted collection; nothing to collect "
                 f"(run without --resume to add more)")
            return None
        note(f"--resume: no collection to resume in {out}{' (empty)' if not existed else ''}; starting fresh")
    if "k" in meta:
        _check_compatible(out, meta, skills, options, cfg)
    if prog is not None:
        _same_call(cfg, prog)
        if prog["skill_names"] != list(skills.names) or OptionSet.from_config(prog["options"]) != options:
            raise ValueError(f"--resume: the interrupted collection in {out} used other skills or options")
        prog["sessions"] += 1
        left = prog["episodes"] - prog["episodes_done"]
        note(f"resuming the collection in {out}: {done_text(prog)}; "
             + (f"collecting the remaining {left} episodes" if left else "writing the dataset"))
        return prog
    n_eps = -(-cfg.transitions // cfg.horizon)
    call = len(meta["calls"])
    prog = {"call": call, "config": dataclasses.asdict(cfg), "env_name": cfg.env,
            "skill_names": list(skills.names), "options": options.config(),
            "seed": cfg.seed, "episodes": n_eps, "batches": -(-n_eps // cfg.num_envs),
            "base_episodes": meta.get("episodes", 0), "base_transitions": meta.get("transitions", 0),
            "batches_done": 0, "episodes_done": 0, "wall_s": 0.0, "sessions": 1}
    write_json(out / PROGRESS, prog)
    return prog


def _same_call(cfg, prog: dict) -> None:
    recorded = prog["config"]
    diff = [f"{f}={getattr(cfg, f)!r} (recorded {recorded.get(f)!r})" for f in CALL_FIELDS
            if recorded.get(f) != getattr(cfg, f)]
    if diff:
        raise ValueError(f"--resume: the interrupted collection in its folder was started with other settings: "
                         f"{', '.join(diff)}; resume with its own settings (leave these options out) or collect "
                         f"into another folder")


def _check_compatible(out: Path, meta: dict, skills, options, cfg) -> None:
    k = skills.k
    if meta["k"] != k or meta["skill_names"] != list(skills.names):
        raise ValueError(f"{out} holds data for skills {meta['skill_names']}, not {list(skills.names)}")
    if meta.get("options") and OptionSet.from_config(meta["options"]) != options:
        raise ValueError(f"{out} holds data over other options than these skills' ({options})")
    if meta["horizon"] != cfg.horizon or meta["tau"] != cfg.tau:
        raise ValueError(f"{out} holds data with horizon {meta['horizon']} and tau {meta['tau']}; "
                         f"extend with the same values")


# ----- commits ----------------------------------------------------------------------------------
def commit_batch(out: Path, prog: dict, b: int, eps: TensorDict) -> None:
    """Commits batch ``b``: its episodes as ``parts/bNNNNN/`` (a memmap TensorDict, written under a
    temp name and renamed), then ``progress.json`` counting it."""
    parts = out / PARTS
    parts.mkdir(exist_ok=True)
    write_memmap(eps, parts / f"b{b:05d}")
    prog["batches_done"] = b + 1
    prog["episodes_done"] += eps.shape[0]
    write_json(out / PROGRESS, prog)


def _load_part(out: Path, b: int) -> TensorDict:
    return TensorDict.load_memmap(str(out / PARTS / f"b{b:05d}")).clone()


def _episodes_to_buffer_rows(eps: TensorDict, first_ep: int, n_opt: int) -> TensorDict:
    n, H = eps["skill"].shape
    return TensorDict({
        "vfs": eps["vfs"][:, :-1], "skill": eps["skill"],
        "action": torch.nn.functional.one_hot(eps["skill"], n_opt),
        "next": {"vfs": eps["vfs"][:, 1:]},
        "episode": (torch.arange(n) + first_ep)[:, None].expand(n, H), "t": torch.arange(H).expand(n, H),
    }, [n, H]).reshape(-1)


def finalize(out: Path, prog: dict, meta: dict, skills, options) -> dict:
    """Appends the committed parts to the buffers, writes ``meta.json``, removes the marker.

    Returns:
        The new ``meta``.

    Raises:
        ValueError: the buffers hold fewer rows than the marker says they held before the call.
    """
    base_eps, base_tr = prog["base_episodes"], prog["base_transitions"]
    new_eps = torch.cat([_load_part(out, b) for b in range(prog["batches"])], 0)
    trans = _episodes_to_buffer_rows(new_eps, base_eps, options.n)
    eps = new_eps
    if base_eps:
        old_trans = open_buffer(buffer_dir(out, "transitions"))[:].exclude("index")
        old_eps = open_buffer(buffer_dir(out, "episodes"))[:].exclude("index")
        if old_trans.shape[0] < base_tr or old_eps.shape[0] < base_eps:
            raise ValueError(f"{out}: the buffers hold fewer rows than before this collection; the dataset is "
                             "damaged")
        trans = torch.cat([old_trans[:base_tr].clone(), trans], 0)
        eps = torch.cat([old_eps[:base_eps].clone(), eps], 0)
    write_buffer(out / "transitions", trans)
    write_buffer(out / "episodes", eps)
    cfg = prog["config"]
    meta = dict(meta)
    meta["calls"] = list(meta.get("calls", []))
    meta.update({"k": skills.k, "skill_names": list(skills.names), "options": options.config(),
                 "horizon": cfg["horizon"], "tau": cfg["tau"], "env_name": prog["env_name"],
                 "on_reach": cfg["on_reach"],
                 "transitions": int(trans.shape[0]), "episodes": int(eps.shape[0]),
                 "skills_manifest": {key: skills.manifest.get(key) for key in ("git_commit", "frames", "metrics")}
                 if hasattr(skills, "manifest") else None})
    call = {"config": cfg, "added_transitions": int(new_eps.shape[0] * cfg["horizon"]), "wall_s": prog["wall_s"]}
    if prog["sessions"] > 1:
        call["sessions"] = prog["sessions"]  # resumed sessions-1 times
    meta["calls"].append(call)
    write_json(out / "meta.json", meta)
    (out / PROGRESS).unlink()
    remove_path(out / PARTS)
    return meta


# ----- episodes ---------------------------------------------------------------------------------
def random_option_episodes(env, *, B: int, horizon: int, n_opt: int, seed: int, bar=None) -> TensorDict:
    """``B`` episodes of ``horizon`` uniformly random options on the high-level ``env``; everything
    random is drawn from ``seed`` (the env was built or re-seeded with it).

    Args:
        env: a batched SkillEnv (``[B]``).
        B: the episodes.
        horizon: options per episode.
        n_opt: the number of options to draw from.
        seed: the seed of the options and of torch's RNG while the episodes run.
        bar: a progress bar updated by ``B`` per step (or ``None``).

    Returns:
        The episodes ``[B]`` on the CPU: ``vfs``, ``skill``, ``regions`` and, where the env has
        one, ``position``.
    """
    g = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):  # nothing may depend on the batches that ran before
        torch.manual_seed(seed)
        td = env.reset()
        low = td["low_level"]
        has_pos = "position" in low.keys()
        vfs, regions, pos, sk = [td["vfs"]], [low["regions"][:, -1]], [low["position"][:, -1]] if has_pos else [], []
        for _ in range(horizon):
            s = torch.randint(n_opt, (B,), generator=g)
            td["action"] = torch.nn.functional.one_hot(s, n_opt)
            td = env.step(td)["next"]
            vfs.append(td["vfs"])
            regions.append(td["low_level", "regions"][:, -1])
            if has_pos:
                pos.append(td["low_level", "position"][:, -1])
            sk.append(s)
            if bar is not None:
                bar.update(B)
    eps = {"vfs": torch.stack(vfs, 1), "skill": torch.stack(sk, 1), "regions": torch.stack(regions, 1)}
    if has_pos:
        eps["position"] = torch.stack(pos, 1)
    return TensorDict(eps, [B]).to("cpu")
