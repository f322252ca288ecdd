"""Recipe: distil the state-based ManiSkill push skills into pixel-based ones (``torchrl-stl distill-pixels``).

DAgger (teacher-student): a privileged state-based teacher labels every frame, a pixel student
learns to match it, chunk after chunk (the pieces: :mod:`torchrl_stl.envs.maniskill.dagger`); every
``eval_every`` chunks the student is evaluated alone. A continued distillation (``init``) starts the
student from a pixel skills folder of the same architecture. Resumable: ``checkpoint.pt`` is written
after every chunk's updates; a resumed run drops chunks committed after it and re-collects them
(every chunk's envs are reseeded from the chunk index, so it collects what an uninterrupted one would).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

from ..envs.maniskill import (
    dagger,
)
from ..progress import progress_bar
from ..setup import load_skills
from .collection import write_memmap
from .common import config_from_json, resolve_device
from .configs import DistillConfig
from .training import SkillTrainingRun, run_folder

__all__ = ["DistillConfig", "load_distill_config", "distill_pixels", "RECIPE"]

RECIPE = "torchrl_stl.recipes.distill_pixels"


def load_distill_config(path: str | None, **overrides) -> DistillConfig:
    """A :class:`DistillConfig` from a JSON file plus non-``None`` overrides (validated)."""
    cfg = config_from_json(DistillConfig, path, **overrides)
    cfg.validate()
    return cfg


def distill_pixels(cfg: DistillConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
                   note: Callable[[str], None] | None = None) -> dict:
    """Distils the pixel push skills; returns the final metrics. Writes ``checkpoint.pt``, ``data/``,
    ``buffer/``, ``skills/`` (the student, with its manifest) and ``logs/`` to ``out`` (locked while it runs).

    Raises:
        RunLockError: another live run writes ``out``.
        SkillCheckpointError: ``resume`` with a corrupt checkpoint or one of other settings.
    """
    cfg.validate()
    cfg = dataclasses.replace(cfg, device=str(resolve_device(cfg.device)))
    with run_folder(out, cfg, recipe=RECIPE, command="distill-pixels", resume=resume, note=note) as ck:
        return _distill(cfg, Path(out), ck, progress=progress)


def _setup(cfg: DistillConfig):
    teacher = load_skills(cfg.teacher, env="maniskill") if cfg.teacher else load_skills(env="maniskill")
    return teacher, dagger.make_student(cfg, teacher)


def _commit_chunk(out: Path, chunk: int, data: TensorDict) -> None:
    (out / dagger.DATA).mkdir(exist_ok=True)
    write_memmap(data, out / dagger.DATA / f"c{chunk:05d}")


def _distill(cfg: DistillConfig, out: Path, ck: dict | None, *, progress: bool) -> dict:
    torch.manual_seed(cfg.seed)
    teacher, student = _setup(cfg)
    teacher.to(cfg.device), student.to(cfg.device)  # built on the CPU: the same start on every device
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    run = SkillTrainingRun(out, cfg, student, parts={"student": student, "optim": opt}, generators={"gen": gen},
                           state={"frames": 0, "chunks": 0, "updates": 0, "wall_s": 0.0, "collect_s": 0.0,
                                  "learn_s": 0.0, "history": []},
                           recipe=RECIPE, command="torchrl-stl distill-pixels",
                           eval_kwargs={"max_steps": cfg.eval_max_steps, "avoid_prob": cfg.avoid_prob})
    run.resume(ck)
    state = run.state
    rb = dagger.replay_buffer(out, cfg, state["chunks"])
    envs = dagger.make_envs(cfg)
    policy = dagger.dagger_policy(student, teacher)
    bar = progress_bar(total=cfg.total_frames, initial=state["frames"], desc="distill", unit="frame",
                       disable=not progress, dynamic_ncols=True)
    run.start_clock()
    stopped = None
    try:
        while state["chunks"] < cfg.chunks and stopped is None:
            c = state["chunks"]
            t0 = time.perf_counter()
            data = dagger.collect_chunk(cfg, envs, policy, c)
            t1 = time.perf_counter()
            row = {"frames": state["frames"] + data.shape[0], "chunk": c, "beta": cfg.beta(c),
                   **dagger.agreement(student, data)}
            _commit_chunk(out, c, data)
            rb.extend(data)
            losses = [dagger.distill_update(student, opt, rb.sample(), cfg) for _ in range(cfg.updates_per_chunk)]
            t2 = time.perf_counter()
            state.update(frames=row["frames"], chunks=c + 1, updates=state["updates"] + len(losses))
            state["collect_s"] += t1 - t0
            state["learn_s"] += t2 - t1
            row.update(loss=sum(losses) / len(losses), collect_fps=data.shape[0] / (t1 - t0),
                       updates_per_s=len(losses) / (t2 - t1), wall_s=run.tick())
            if (cfg.eval_every and (c + 1) % cfg.eval_every == 0) or c + 1 == cfg.chunks:
                previous = run.last_eval()
                row.update(run.evaluate(200_000 + c))
                stopped = run.early_stop(previous, row)
            state["history"].append(row)
            run.log(row, state["frames"])
            bar.update(data.shape[0])
            bar.set_postfix(agree=f"{row['agreement']:.2f}", beta=f"{row['beta']:.2f}",
                            eval_min=f"{run.last_eval().get('eval_success_min', float('nan')):.2f}")
            run.save_checkpoint()
    finally:
        bar.close()
        envs.close()
    state["stopped"] = stopped or f"budget of {cfg.chunks} chunks reached"
    run.save(state["stopped"], frames=state["frames"], updates=state["updates"], chunks=state["chunks"],
             collect_s=state["collect_s"], learn_s=state["learn_s"],
             dataset_bytes=sum(p.stat().st_size for p in (out / dagger.DATA).rglob("*") if p.is_file()))
    return {**run.last_eval(), "frames": state["frames"], "wall_s": state["wall_s"],
            "agreement": state["history"][-1]["agreement"] if state["history"] else None}
