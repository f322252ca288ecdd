"""Recipe: collect VFS transitions with uniformly random skills (``torchrl-stl collect``).

Runs a batched SkillEnv over random layouts of the skills' low-level env (any env that meets the
:class:`~torchrl_stl.envs.EnvContract`: ZoneEnv, ManiSkill one episode at a time, or the user's);
every episode executes ``horizon`` random options (the skills' goals, with an avoid set for
reach-avoid skills) of ``tau`` low-level steps each. Two on-disk TorchRL replay
buffers (memory-mapped) are written under ``out/``:

* ``transitions``: one entry per high-level step: ``vfs`` ``[k]``, ``action`` (one-hot over the
  options), ``skill`` (the option's index), ``("next", "vfs")`` ``[k]``, ``episode`` (index),
  ``t`` (step);
* ``episodes``: one entry per episode: ``vfs`` ``[H+1, k]``, ``skill`` ``[H]``, ``regions``
  ``[H+1, k]`` (the contract's region signal at the high-level steps) and, where the contract has a
  2-D position, ``position`` ``[H+1, 2]`` (for multi-step evaluation and plots);
* ``meta.json``: what the data is (skills, options, horizon, tau, counts) and one record per call.

Re-running with the same ``out`` extends the dataset (new seeds continue the old ones).

Writing as it goes: each batch of ``num_envs`` episodes is committed as soon as it finishes, so a
killed run loses at most the batch in flight. While a call runs, ``out/`` also holds

* ``progress.json``: the commit marker (written atomically: a temp file, then ``os.replace``):
  the call's resolved config, its seeds, the size of the dataset before it (``base_episodes``,
  ``base_transitions``) and ``batches_done``, the number of committed batches;
* ``parts/b00000/``, ``parts/b00001/``, ...: one memory-mapped TensorDict of episodes per batch
  (written as ``bNNNNN.tmp/``, renamed into place, then counted in ``progress.json``);
* ``run.lock``: the :class:`~torchrl_stl.recipes.runlock.RunLock` of the running process.

When every batch is in, the parts are appended to the two buffers (each written to
``<name>.tmp/``, swapped in through ``<name>.old/``), ``meta.json`` is replaced, and
``progress.json`` and ``parts/`` are removed. ``collect --resume`` finishes an interrupted call
(its own config, up to its requested count); batch ``b`` of a call always uses the seed
``derive_seed(seed, "collect", call, b)`` (:func:`batch_seed`), so a resumed collection equals an
uninterrupted one, and no two calls or seeds replay each other's episodes. Leftovers of a
killed write (temp and scratch folders, uncommitted parts) are removed with a one-line note.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from ..configs import count, option
from ..envs.registry import contract_of
from ..modules.options import OptionSet
from ..progress import progress_bar
from ..seeding import derive_seed
from .common import device_help, device_option, env_help, env_option, resolve_device
from .loading import default_options, load_skills, make_skill_env, resolve_defaults
from .runlock import RunLock

__all__ = ["CollectConfig", "collect", "load_dataset", "open_buffer", "interrupted_collection", "write_memmap"]

log = logging.getLogger(__name__)

PROGRESS = "progress.json"
PARTS = "parts"
BUFFERS = ("transitions", "episodes")
# the fields of a call that a resumed call must share (``threads`` may differ)
_CALL_FIELDS = ("transitions", "horizon", "num_envs", "tau", "seed", "skills", "on_reach", "env")


@dataclass
class CollectConfig:
    """Options of data collection.

    Attributes:
        transitions: high-level transitions to add (the paper: 40,000).
        horizon: high-level steps per episode.
        num_envs: parallel envs (ManiSkill's CPU backend: episodes run one at a time); also the
            episodes of one committed batch.
        tau: low-level steps per skill execution (``None``: the env's default).
        on_reach: SkillEnv ``on_reach`` (``None``: the env's default).
        seed: base seed (batch b of call c into a folder uses ``derive_seed(seed, "collect", c, b)``).
        skills: skill folder (default: the shipped asset).
        threads: torch threads.
        env: whose shipped skills to use when ``skills`` is not given (``None``: zones); with
            ``skills``, the env they must have been trained for (``None``: theirs).
        device: where the skills and the env run (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"``;
            ManiSkill on CUDA: its GPU simulator); the dataset is written on the CPU either way, and a
            resume may use another device.
    """

    transitions: int = option(40_000, parse=count(1), help="transitions to add (default {default})")
    horizon: int = option(24, parse=count(1, 10_000), help="high-level steps per episode (default {default})")
    num_envs: int = option(500, parse=count(1, 100_000),
                           help="parallel envs = episodes per committed batch (default {default})")
    tau: int | None = option(None, parse=count(1, 100_000),
                             help="low-level steps per skill (default: the env's, zones 100, maniskill 50)")
    seed: int = option(0, help="base seed (default {default})")
    skills: str | None = option(None, help="skill folder (default: the shipped asset)")
    threads: int = 1
    on_reach: str | None = option(None, choices=("continue", "hold"),
                                  help="what a skill does at its goal (default: the skills' own, else the env's)")
    env: str | None = option(None, parse=env_option, metavar="ENV", help=env_help(
        "whose shipped skills: {names} or package.module:attribute (an EnvContract) (default: the --skills' env, "
        "else zones)"))
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=device_help("the skills and the env"))


# ----- small file helpers -----------------------------------------------------------------------
def _write_json_atomic(path: Path, payload: dict) -> None:
    """Writes ``payload`` to ``path`` through a temp file and ``os.replace`` (never half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        fh.write(json.dumps(payload, indent=2, default=str) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _rmtree(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def write_memmap(data: TensorDict, final: Path) -> None:
    """Writes ``data`` as a memory-mapped TensorDict at ``final``, replacing what is there: under
    ``final.tmp`` first, then renamed into place (a killed write leaves no half folder at ``final``)."""
    tmp = final.with_name(final.name + ".tmp")
    _rmtree(tmp)
    _rmtree(final)
    data.memmap(prefix=str(tmp))
    tmp.replace(final)


def _buffer_dir(d: Path, name: str) -> Path:
    """``d/name``, or its ``.old`` copy where a killed swap left only that."""
    path = d / name
    old = d / f"{name}.old"
    if not (path / "buffer_metadata.json").exists() and (old / "buffer_metadata.json").exists():
        return old
    return path


def open_buffer(path: Path, batch_size: int = 256):
    """Loads a dumped replay buffer of :func:`collect` (memory-mapped).

    Args:
        path: the buffer folder (e.g. ``out/transitions``).
        batch_size: the sampling batch size.

    Returns:
        A ``TensorDictReplayBuffer`` over the memory-mapped storage.

    Raises:
        FileNotFoundError: ``path`` holds no dumped buffer.
    """
    path = Path(path)
    if not (path / "buffer_metadata.json").exists():
        raise FileNotFoundError(f"no replay buffer in {path}")
    size = json.loads((path / "storage" / "meta.json").read_text())["shape"][0]
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(size), batch_size=batch_size)
    rb.loads(str(path))
    rb._batch_size = batch_size  # loads() restores the batch size the buffer was dumped with (none)
    return rb


def _write_buffer(path: Path, data: TensorDict) -> None:
    """Writes ``data`` as a dumped memmap replay buffer at ``path``, replacing what is there.

    The buffer is built in ``<name>.tmp_scratch/``, dumped to ``<name>.tmp/``, then swapped in
    (the previous one moves to ``<name>.old/`` until the new one is in place), so a kill at any
    point leaves either the previous or the new buffer readable (:func:`_buffer_dir`).
    """
    path = Path(path)
    tmp, scratch, old = (path.with_name(path.name + s) for s in (".tmp", ".tmp_scratch", ".old"))
    for p in (tmp, scratch):  # leftovers of a killed write would make the memmaps "already exist"
        _rmtree(p)
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(data.shape[0], scratch_dir=str(scratch)))
    rb.extend(data)
    rb.dumps(str(tmp))
    if (path / "buffer_metadata.json").exists():
        _rmtree(old)
        path.replace(old)
    else:
        _rmtree(path)
    tmp.replace(path)
    _rmtree(old)
    _rmtree(scratch)


def _read_progress(d: Path) -> dict | None:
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


def interrupted_collection(directory: str | Path) -> dict | None:
    """The commit marker of an interrupted :func:`collect` call in ``directory``, if any.

    Args:
        directory: a dataset folder.

    Returns:
        ``None``, or the contents of ``progress.json``: ``config`` (the call's resolved
        :class:`CollectConfig` fields), ``batches``, ``batches_done``, ``episodes``,
        ``episodes_done`` and the seeds.

    Raises:
        ValueError: the marker is unreadable.
    """
    return _read_progress(Path(directory))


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
    prog = _read_progress(d) if (d / PROGRESS).exists() else None
    if not meta_path.exists():
        if prog is not None:
            raise FileNotFoundError(
                f"no complete dataset in {d}: a collection was interrupted there ({_done_text(prog)}); "
                f"finish it with `torchrl-stl collect --resume --out {d}`")
        raise FileNotFoundError(f"no collected dataset in {d} (run `torchrl-stl collect --out {d}`)")
    meta = json.loads(meta_path.read_text())
    trans = open_buffer(_buffer_dir(d, "transitions"))[:].exclude("index")
    eps = open_buffer(_buffer_dir(d, "episodes"))[:].exclude("index")
    # a killed extension may have swapped in one longer buffer before meta.json: meta's counts rule
    n_tr, n_ep = meta.get("transitions", trans.shape[0]), meta.get("episodes", eps.shape[0])
    if trans.shape[0] < n_tr or eps.shape[0] < n_ep:
        raise FileNotFoundError(f"{d}: the buffers hold fewer rows ({trans.shape[0]} transitions, {eps.shape[0]} "
                                f"episodes) than meta.json counts ({n_tr}, {n_ep}); the dataset is damaged")
    if prog is not None and prog.get("call", 0) >= len(meta.get("calls", [])):
        log.warning("%s: an interrupted collection (%s) is not included; `torchrl-stl collect --resume --out %s` "
                    "finishes it", d, _done_text(prog), d)
    return trans[:n_tr].clone(), eps[:n_ep].clone(), meta


def _done_text(prog: dict) -> str:
    H = prog["config"]["horizon"]
    return (f"{prog['episodes_done']} of {prog['episodes']} episodes committed, "
            f"{prog['episodes_done'] * H} of {prog['episodes'] * H} transitions")


# ----- recovery ---------------------------------------------------------------------------------
def _clean_leftovers(out: Path, prog: dict | None, note: Callable[[str], None], removed: list[str]) -> None:
    """Removes what a killed write left in ``out`` and restores a buffer that a killed swap left
    only as ``<name>.old/``; one note names all of it (with ``removed``: what the caller removed)."""
    removed, restored = list(removed), []
    for name in BUFFERS:
        path, old = out / name, out / f"{name}.old"
        if old.exists():
            if not (path / "buffer_metadata.json").exists() and (old / "buffer_metadata.json").exists():
                _rmtree(path)
                old.replace(path)
                restored.append(name)
            else:
                _rmtree(old)
                removed.append(old.name + "/")
        for suffix in (".tmp", ".tmp_scratch"):
            p = out / f"{name}{suffix}"
            if p.exists() or p.is_symlink():
                _rmtree(p)
                removed.append(p.name + "/")
    for p in (out / "meta.json.tmp", out / f"{PROGRESS}.tmp"):
        if p.exists():
            p.unlink()
            removed.append(p.name)
    parts = out / PARTS
    if parts.is_dir():
        done = prog["batches_done"] if prog is not None else 0
        keep = {f"b{b:05d}" for b in range(done)}
        stray = sorted(p for p in parts.iterdir() if p.name not in keep)
        for p in stray:
            _rmtree(p)
        if stray:
            removed.append(f"{len(stray)} uncommitted batch{'es' if len(stray) != 1 else ''} in {PARTS}/")
        if prog is None:
            _rmtree(parts)
    if not (out / "meta.json").exists() and prog is None:
        for name in BUFFERS:  # buffers without meta.json: a first call killed while writing them
            if (out / name).exists():
                _rmtree(out / name)
                removed.append(name + "/")
    if removed or restored:
        what = []
        if removed:
            what.append("removed " + ", ".join(removed))
        if restored:
            what.append("restored the previous " + " and ".join(restored))
        note(f"cleaned up after a killed write in {out}: {'; '.join(what)}")


def _same_call(cfg: CollectConfig, prog: dict) -> None:
    recorded = prog["config"]
    diff = [f"{f}={getattr(cfg, f)!r} (recorded {recorded.get(f)!r})" for f in _CALL_FIELDS
            if recorded.get(f) != getattr(cfg, f)]
    if diff:
        raise ValueError(f"--resume: the interrupted collection in its folder was started with other settings: "
                         f"{', '.join(diff)}; resume with its own settings (leave these options out) or collect "
                         f"into another folder")


def _check_compatible(out: Path, meta: dict, skills, options, cfg: CollectConfig) -> None:
    k = skills.k
    if meta["k"] != k or meta["skill_names"] != list(skills.names):
        raise ValueError(f"{out} holds data for skills {meta['skill_names']}, not {list(skills.names)}")
    if meta.get("options") and OptionSet.from_config(meta["options"]) != options:
        raise ValueError(f"{out} holds data over other options than these skills' ({options})")
    if meta["horizon"] != cfg.horizon or meta["tau"] != cfg.tau:
        raise ValueError(f"{out} holds data with horizon {meta['horizon']} and tau {meta['tau']}; "
                         f"extend with the same values")


# ----- one batch --------------------------------------------------------------------------------
def _env_for_batch(env, skills, options, cfg: CollectConfig, B: int, seed: int, contract):
    """The batch's high-level env: a new one seeded ``seed``, or (one simulator, e.g. ManiSkill's
    CPU backend) the same one re-seeded."""
    if env is None or not contract.one_simulator:
        return make_skill_env(skills, B, seed=seed, env=contract, tau=cfg.tau, on_reach=cfg.on_reach,
                              options=options, device=cfg.device)
    env.set_seed(seed)
    return env


def batch_seed(prog: dict, b: int) -> int:
    """The seed of batch ``b`` of the call that ``prog`` (its ``progress.json``) describes: a child
    of the call's seed and index (:func:`~torchrl_stl.seeding.derive_seed`); a progress file of an
    older version (``seed0``) keeps its ``seed0 + b``, so its resume still equals the uninterrupted run."""
    if "seed0" in prog:
        return prog["seed0"] + b
    return derive_seed(prog["seed"], "collect", prog["call"], b)


def _run_batches_sharded(out: Path, prog: dict, cfg: CollectConfig, skills, options, contract, *, progress: bool,
                         workers: int, ray_address: str | None) -> int:
    """:func:`_run_batches` on Ray actors: batches run anywhere, and are committed in order."""
    from ..distributed import map_ordered, ray_session

    n_eps, H = prog["episodes"], cfg.horizon
    items = [(b, min(cfg.num_envs, n_eps - b * cfg.num_envs), batch_seed(prog, b))
             for b in range(prog["batches_done"], prog["batches"])]
    t0, wall0 = time.perf_counter(), prog["wall_s"]
    bar = progress_bar(total=n_eps * H, initial=prog["episodes_done"] * H, desc="collect", unit="transition",
                       disable=not progress)
    waiting, added = {}, [0]

    def commit_ready(i: int, eps: TensorDict) -> None:
        waiting[items[i][0]] = eps
        while prog["batches_done"] in waiting:  # the next batch in order is here
            b = prog["batches_done"]
            eps = waiting.pop(b)
            prog["wall_s"] = wall0 + time.perf_counter() - t0
            _commit_batch(out, prog, b, eps)
            added[0] += eps.shape[0] * H
            bar.update(eps.shape[0] * H)

    try:
        with ray_session(workers, ray_address):
            map_ordered(_worker_state, _worker_batch, items, workers=workers,
                        state_args=(skills, options, cfg, contract, H),
                        on_result=commit_ready)
    finally:
        bar.close()
    prog["wall_s"] = wall0 + time.perf_counter() - t0
    return added[0]


def _worker_state(skills, options, cfg: CollectConfig, contract, horizon: int) -> dict:
    return {"skills": skills, "options": options, "cfg": cfg, "contract": contract, "H": horizon, "env": None}


def _worker_batch(state: dict, item) -> TensorDict:
    _, B, seed = item
    state["env"] = _env_for_batch(state["env"], state["skills"], state["options"], state["cfg"], B, seed,
                                  state["contract"])
    return _run_batch(state["env"], B=B, horizon=state["H"], n_opt=state["options"].n, seed=seed, bar=None)


def _run_batch(env, *, B: int, horizon: int, n_opt: int, seed: int, bar) -> TensorDict:
    """``B`` episodes of ``horizon`` uniformly random options; everything random is drawn from
    ``seed`` (the env was built or re-seeded with it)."""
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


def _commit_batch(out: Path, prog: dict, b: int, eps: TensorDict) -> None:
    """Commits batch ``b``: its episodes as ``parts/bNNNNN/`` (a memmap TensorDict, written under a
    temp name and renamed), then ``progress.json`` counting it."""
    parts = out / PARTS
    parts.mkdir(exist_ok=True)
    write_memmap(eps, parts / f"b{b:05d}")
    prog["batches_done"] = b + 1
    prog["episodes_done"] += eps.shape[0]
    _write_json_atomic(out / PROGRESS, prog)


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


def _finalize(out: Path, prog: dict, meta: dict, skills, options) -> dict:
    """Appends the committed parts to the buffers, writes ``meta.json``, removes the marker."""
    base_eps, base_tr = prog["base_episodes"], prog["base_transitions"]
    new_eps = torch.cat([_load_part(out, b) for b in range(prog["batches"])], 0)
    trans = _episodes_to_buffer_rows(new_eps, base_eps, options.n)
    eps = new_eps
    if base_eps:
        old_trans = open_buffer(_buffer_dir(out, "transitions"))[:].exclude("index")
        old_eps = open_buffer(_buffer_dir(out, "episodes"))[:].exclude("index")
        if old_trans.shape[0] < base_tr or old_eps.shape[0] < base_eps:
            raise ValueError(f"{out}: the buffers hold fewer rows than before this collection; the dataset is "
                             "damaged")
        trans = torch.cat([old_trans[:base_tr].clone(), trans], 0)
        eps = torch.cat([old_eps[:base_eps].clone(), eps], 0)
    _write_buffer(out / "transitions", trans)
    _write_buffer(out / "episodes", eps)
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
    _write_json_atomic(out / "meta.json", meta)
    (out / PROGRESS).unlink()
    _rmtree(out / PARTS)
    return meta


# ----- the recipe -------------------------------------------------------------------------------
@torch.no_grad()
def collect(cfg: CollectConfig, out: str | Path, *, skills=None, resume: bool = False, progress: bool = True,
            note: Callable[[str], None] | None = None, workers: int = 1, ray_address: str | None = None) -> dict:
    """Collects ``cfg.transitions`` transitions into ``out`` (extending what is there), committing
    each batch of ``cfg.num_envs`` episodes as it finishes (see the module docstring).

    Args:
        cfg: what to collect (``cfg.env`` may be an :class:`~torchrl_stl.envs.EnvContract`).
        out: the dataset folder (created if missing; locked while this runs).
        skills: the skills as an object (any :class:`~torchrl_stl.modules.Skills`) instead of
            ``cfg.skills``; their ``meta["env_name"]`` or ``cfg.env`` names the env.
        resume: finish the interrupted call in ``out`` (with its own settings: ``cfg`` must agree
            on every field but ``threads``); with nothing interrupted, an empty ``out`` starts
            fresh and a complete one is left as it is.
        progress: show a progress bar.
        note: receives one-line notes (resuming, starting fresh, leftovers cleaned, a stale lock
            taken over); default: logged at WARNING.
        workers: with ``> 1``, the batches run on that many Ray actors (:mod:`torchrl_stl.distributed`),
            each with its own simulator; every batch is seeded by its index, and batches are
            committed in order as they come in, so the dataset (and a resume) is the serial one's.
        ray_address: a Ray cluster to join (``None``: a local instance).

    Returns:
        The dataset's ``meta`` (as in ``meta.json``), plus ``"this_run"``: ``added_transitions``
        (collected by this process), ``wall_s``, ``resumed`` and ``nothing_to_do``.

    Raises:
        ValueError: ``out`` holds data of other skills, options, horizon or tau; an interrupted
            call without ``resume``; ``resume`` with other settings than the interrupted call's.
        RunLockError: another live run is writing ``out``.
    """
    note = note or log.warning
    derive_seed(cfg.seed)  # any seed in [0, 2**64 - 1]; else a one-line error before any work
    if cfg.transitions < 1 or cfg.horizon < 1 or cfg.num_envs < 1:
        raise ValueError(f"transitions, horizon and num_envs must be positive (got {cfg.transitions}, "
                         f"{cfg.horizon}, {cfg.num_envs})")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: not a folder")
    existed = out.is_dir() and any(out.iterdir())
    with RunLock(out, command="collect", note=note):
        device = resolve_device(cfg.device)
        if skills is not None and cfg.skills:
            raise ValueError(f"give the skills either as a path (cfg.skills = {cfg.skills!r}) or as an object, not both")
        skills = (load_skills(cfg.skills, env=cfg.env) if skills is None else skills).to(device)
        spec = contract_of(skills, cfg.env)
        cfg = dataclasses.replace(resolve_defaults(cfg, skills, ("tau", "on_reach"), env=spec), env=spec.name,
                                  num_envs=1 if spec.one_simulator and device.type == "cpu" else cfg.num_envs,
                                  device=str(device))  # ManiSkill's CPU backend: one env; its GPU one: N
        options = default_options(skills)
        meta = json.loads((out / "meta.json").read_text()) if (out / "meta.json").exists() else {"calls": []}
        prog = _open_call(out, cfg, meta, skills, options, resume=resume, existed=existed, note=note)
        if prog is None:  # nothing to do
            return {**meta, "this_run": {"added_transitions": 0, "wall_s": 0.0, "resumed": False,
                                         "nothing_to_do": True}}
        this_run = {"added_transitions": 0, "wall_s": 0.0, "resumed": prog["sessions"] > 1, "nothing_to_do": False}
        t0 = time.perf_counter()
        if workers > 1:
            this_run["added_transitions"] = _run_batches_sharded(out, prog, cfg, skills, options, spec,
                                                                 progress=progress, workers=workers,
                                                                 ray_address=ray_address)
        else:
            this_run["added_transitions"] = _run_batches(out, prog, cfg, skills, options, spec, progress=progress)
        meta = _finalize(out, prog, meta, skills, options)
        this_run["wall_s"] = time.perf_counter() - t0
        log.info("collected %d transitions in %.1f s", this_run["added_transitions"], this_run["wall_s"])
        return {**meta, "this_run": this_run}


def _open_call(out: Path, cfg: CollectConfig, meta: dict, skills, options, *, resume: bool, existed: bool,
               note: Callable[[str], None]) -> dict | None:
    """The commit marker of the call to run: the interrupted one (with ``resume``) or a new one
    (written to ``progress.json``); ``None`` when ``resume`` finds a complete dataset and nothing
    interrupted. Cleans what killed writes left first."""
    prog = _read_progress(out)
    finished = []
    if prog is not None and prog.get("call", 0) < len(meta["calls"]):
        prog = None  # killed after meta.json was written: that call is complete, only its marker is left
        (out / PROGRESS).unlink()
        finished.append(PROGRESS)
        if (out / PARTS).exists():
            _rmtree(out / PARTS)
            finished.append(f"{PARTS}/")
    _clean_leftovers(out, prog, note, finished)
    if prog is not None and not resume:
        raise ValueError(f"{out} holds an interrupted collection ({_done_text(prog)}); finish it with "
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
        note(f"resuming the collection in {out}: {_done_text(prog)}; "
             + (f"collecting the remaining {left} episodes" if left else "writing the dataset"))
        return prog
    n_eps = -(-cfg.transitions // cfg.horizon)
    call = len(meta["calls"])
    prog = {"call": call, "config": dataclasses.asdict(cfg), "env_name": cfg.env,
            "skill_names": list(skills.names), "options": options.config(),
            "seed": cfg.seed, "episodes": n_eps, "batches": -(-n_eps // cfg.num_envs),
            "base_episodes": meta.get("episodes", 0), "base_transitions": meta.get("transitions", 0),
            "batches_done": 0, "episodes_done": 0, "wall_s": 0.0, "sessions": 1}
    _write_json_atomic(out / PROGRESS, prog)
    return prog


def _run_batches(out: Path, prog: dict, cfg: CollectConfig, skills, options, contract, *, progress: bool) -> int:
    """Runs and commits the call's remaining batches; returns the transitions added."""
    n_eps, H = prog["episodes"], cfg.horizon
    one_simulator = contract.one_simulator
    t0, wall0 = time.perf_counter(), prog["wall_s"]
    bar = progress_bar(total=n_eps * H, initial=prog["episodes_done"] * H, desc="collect", unit="transition",
               disable=not progress)
    env, added = None, 0
    try:
        for b in range(prog["batches_done"], prog["batches"]):
            B = min(cfg.num_envs, n_eps - b * cfg.num_envs)
            env = _env_for_batch(env, skills, options, cfg, B, batch_seed(prog, b), contract)
            eps = _run_batch(env, B=B, horizon=H, n_opt=options.n, seed=batch_seed(prog, b), bar=bar)
            prog["wall_s"] = wall0 + time.perf_counter() - t0
            _commit_batch(out, prog, b, eps)
            added += B * H
    finally:
        bar.close()
        if env is not None and one_simulator:
            env.env.close()
    prog["wall_s"] = wall0 + time.perf_counter() - t0
    return added
