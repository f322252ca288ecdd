"""Recipe: collect VFS transitions with uniformly random skills (``torchrl-stl collect``).

Runs a batched SkillEnv over random layouts of the skills' low-level env (any env that meets the
:class:`~torchrl_stl.envs.EnvContract`: ZoneEnv, ManiSkill one episode at a time, or the user's);
every episode executes ``horizon`` random options (the skills' goals, with an avoid set for
reach-avoid skills) of ``tau`` low-level steps each. The dataset (two memory-mapped TorchRL replay
buffers and ``meta.json``) and how it is committed batch by batch are
:mod:`torchrl_stl.data.collected`'s.

Re-running with the same ``out`` extends the dataset (new seeds continue the old ones).
``collect --resume`` finishes an interrupted call (its own config, up to its requested count);
batch ``b`` of a call always uses the seed ``derive_seed(seed, "collect", call, b)``
(:func:`batch_seed`), so a resumed collection equals an uninterrupted one, and no two calls or
seeds replay each other's episodes.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

from ..data.collected import commit_batch as _commit_batch
from ..data.collected import (
    finalize,
    interrupted_collection,
    load_dataset,
    open_buffer,
    open_call,
    random_option_episodes,
    write_memmap,
)
from ..envs.registry import contract_of
from ..progress import progress_bar
from ..runs import RunFolder
from ..seeding import derive_seed
from ..setup import default_options, load_skills, make_skill_env, resolve_defaults
from .common import resolve_device
from .configs import CollectConfig

__all__ = ["CollectConfig", "collect", "load_dataset", "open_buffer", "interrupted_collection", "write_memmap"]

log = logging.getLogger(__name__)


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
    run = RunFolder(out, command="collect", note=note, error=ValueError)
    run.check()
    existed = out.is_dir() and any(out.iterdir())
    with run:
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
        prog = open_call(out, cfg, meta, skills, options, resume=resume, existed=existed, note=note)
        if prog is None:  # nothing to do
            return {**meta, "this_run": {"added_transitions": 0, "wall_s": 0.0, "resumed": False,
                                         "nothing_to_do": True}}
        this_run = {"added_transitions": 0, "wall_s": 0.0, "resumed": prog["sessions"] > 1, "nothing_to_do": False}
        t0 = time.perf_counter()
        this_run["added_transitions"] = _run_batches(out, prog, cfg, skills, options, spec, progress=progress,
                                                     workers=workers, ray_address=ray_address)
        meta = finalize(out, prog, meta, skills, options)
        this_run["wall_s"] = time.perf_counter() - t0
        log.info("collected %d transitions in %.1f s", this_run["added_transitions"], this_run["wall_s"])
        return {**meta, "this_run": this_run}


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


def _run_batches(out: Path, prog: dict, cfg: CollectConfig, skills, options, contract, *, progress: bool,
                 workers: int = 1, ray_address: str | None = None) -> int:
    """Runs and commits the call's remaining batches, in order (with ``workers > 1`` on Ray actors,
    committed as they come in); returns the transitions added."""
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
            if workers > 1:  # the serial batches update the bar as they run
                bar.update(eps.shape[0] * H)

    state = _worker_state(skills, options, cfg, contract, H)
    try:
        if workers > 1:
            from ..distributed import map_ordered, ray_session

            with ray_session(workers, ray_address):
                map_ordered(_worker_state, _worker_batch, items, workers=workers,
                            state_args=(skills, options, cfg, contract, H), on_result=commit_ready)
        else:
            for i, item in enumerate(items):
                commit_ready(i, _worker_batch(state, item, bar=bar))
    finally:
        bar.close()
        if state["env"] is not None and contract.one_simulator:
            state["env"].env.close()
    prog["wall_s"] = wall0 + time.perf_counter() - t0
    return added[0]


def _worker_state(skills, options, cfg: CollectConfig, contract, horizon: int) -> dict:
    return {"skills": skills, "options": options, "cfg": cfg, "contract": contract, "H": horizon, "env": None}


def _worker_batch(state: dict, item, bar=None) -> TensorDict:
    _, B, seed = item
    state["env"] = _env_for_batch(state["env"], state["skills"], state["options"], state["cfg"], B, seed,
                                  state["contract"])
    return random_option_episodes(state["env"], B=B, horizon=state["H"], n_opt=state["options"].n, seed=seed, bar=bar)
