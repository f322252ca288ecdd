"""Recipe: the paper's Table II / Table I experiments (``torchrl-stl evaluate``).

Every episode draws a fresh random layout and random distinct colours for the roles i, j, k of
the task template (seeded), plans with the chosen planner on the learned VFS dynamics, executes
the skills in the real low-level env (any env that meets the :class:`~torchrl_stl.envs.EnvContract`:
ZoneEnv, ManiSkill or the user's own; open or closed loop) and scores SR, strict SR, NoC, the
realised robustness, and the ground-truth task success (the formula on the env's own region
signal at every low-level step, :func:`torchrl_stl.metrics.task_success`). Episodes run in
batches: one planning call plans every episode of a batch.

``--trajectories PATH`` keeps the physical traces (:data:`TRAJECTORY_KEYS`) for re-scoring
(:func:`trajectories_task_success`) and pictures.
"""

from __future__ import annotations

import dataclasses
import time

from ..modules.planners.factory import DEFAULT_SETTING, PAPER_SETTING, make_planner, planner_choices
from ..progress import progress_bar
from ..results import EvaluationResult
from ..scoring import METRICS_LEGEND
from ..setup.evaluation import draw_batches, finish_evaluation, prepare_evaluation, worker_batch, worker_evaluation
from ..trajectories import TRAJECTORY_KEYS, load_trajectories, save_trajectories, trajectories_task_success
from .common import check_output_path
from .configs import EvaluateConfig, PlanningOptions

__all__ = ["EvaluateConfig", "PlanningOptions", "evaluate", "make_planner", "planner_choices", "DEFAULT_SETTING",
           "PAPER_SETTING", "TRAJECTORY_KEYS", "save_trajectories", "load_trajectories", "trajectories_task_success",
           "METRICS_LEGEND"]


def evaluate(cfg: EvaluateConfig, *, planner=None, skills=None, dynamics=None, skill_env=None,
             progress: bool = True, workers: int = 1, ray_address: str | None = None) -> EvaluationResult:
    """Runs the evaluation; returns the summary (and per-episode records under ``"per_episode"``).

    With only ``cfg`` this is ``torchrl-stl evaluate``; the keywords swap in objects. Given the
    same configuration, a registered name, its factory or the loaded skills / dynamics give the
    same result as the CLI (timings aside).

    Args:
        cfg: the options.
        planner: ``None`` (``cfg.planner``); a registered name; a factory, called for every batch
            of episodes as ``factory(model_env, objective, *, horizon, choices, batch, num_candidates,
            iterations, seed, dtype, chunk_size, switch_penalty, sticky)`` with the keywords its
            signature names (a planner class whose ``__init__`` names the ones it uses works as
            is); or a ready planner object, reused for every batch: since the objective (each
            episode's role assignment) and the options it may pick change per batch, it must
            implement :class:`~torchrl_stl.modules.planners.RetargetablePlanner`
            (``set_objective(objective, *, choices=None)``, called before each batch) and keeps its
            own seed and budget. The result's ``"planner"`` is the registered name, else the
            factory's ``__name__`` or the object's class name. The ``vfs`` baseline objective is
            used only for the name ``vfs``.
        skills: a :class:`~torchrl_stl.modules.SkillLibrary` instead of ``cfg.skills``.
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` instead of ``cfg.dynamics``.
        skill_env: a high-level env (:func:`~torchrl_stl.setup.make_skill_env`) used for
            every batch instead of a fresh one per batch: its batch size is the batch (``cfg.episodes``
            must be a multiple), its ``tau`` / ``on_reach`` fill or must match the config's, its
            options must be those planned over; layouts come from its own generator. It is not closed.
        progress: show a progress bar.
        workers: with ``> 1``, the batches run on that many Ray actors (:mod:`torchrl_stl.distributed`;
            a local Ray instance, or the cluster at ``ray_address``), each building the evaluation
            from ``cfg`` once. Every batch is seeded by its first episode's index (layouts, planner,
            roles drawn up front), so the result equals the serial one, timings aside (ManiSkill's CPU
            physics carries a little state across resets: there, the last digits may differ). Needs the
            planner by name and the assets as paths.
        ray_address: a Ray cluster to join (``None``: start a local instance).

    Returns:
        The summary dict (what ``--json`` writes).
    """
    if workers > 1 and not (isinstance(planner, (str, type(None))) and skills is None and dynamics is None
                            and skill_env is None):
        raise ValueError("workers > 1 builds everything in the workers: give the planner by name and the skills / "
                         "dynamics as paths in the config (no objects, no skill_env)")
    check_output_path(cfg.trajectories, option="--trajectories")  # before the long run
    run = prepare_evaluation(cfg, planner, skills, dynamics, skill_env)
    cfg = run.cfg
    batches = draw_batches(cfg, run.skills.k, run.fixed_assignment)
    bar = progress_bar(total=cfg.episodes, desc=f"{cfg.task} {cfg.planner}{' closed' if cfg.closed_loop else ''}",
                       unit="episode", disable=not progress)
    t_start = time.perf_counter()
    if workers > 1:
        from ..distributed import map_ordered, ray_session

        with ray_session(workers, ray_address):
            outs = map_ordered(worker_evaluation, worker_batch, batches, workers=workers,
                               state_args=(dataclasses.replace(cfg, trajectories=None),),
                               on_result=lambda i, _: bar.update(batches[i][1]))
    else:
        outs = []
        try:
            for b0, B, assign in batches:
                outs.append(run.batch(b0, B, assign, skill_env))
                bar.update(B)
        finally:  # the simulator is closed on an error too
            run.close()
    bar.close()
    return finish_evaluation(run, outs, wall=time.perf_counter() - t_start)


