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
from dataclasses import dataclass

from ..configs import count, number, option
from ..envs.contract import EnvContract
from ..modules.planners.factory import DEFAULT_SETTING, PAPER_SETTING, make_planner, planner_choices
from ..modules.planners.precision import DTYPES
from ..progress import progress_bar
from ..results import EvaluationResult
from ..scoring import METRICS_LEGEND
from ..setup import AVOID_MODES, BETWEEN_SAMPLES
from ..setup.evaluation import draw_batches, finish_evaluation, prepare_evaluation, worker_batch, worker_evaluation
from ..trajectories import TRAJECTORY_KEYS, load_trajectories, save_trajectories, trajectories_task_success
from .common import check_output_path, device_help, device_option, env_help, env_option, shield_option

__all__ = ["EvaluateConfig", "PlanningOptions", "evaluate", "make_planner", "planner_choices", "DEFAULT_SETTING",
           "PAPER_SETTING", "TRAJECTORY_KEYS", "save_trajectories", "load_trajectories", "trajectories_task_success",
           "METRICS_LEGEND"]


@dataclass
class PlanningOptions:
    """The options ``plan`` and ``evaluate`` share (each is documented on :class:`EvaluateConfig`)."""

    planner: str | None = option(None, choices=lambda: planner_choices(), help=lambda: (
        f"one of the registered planners ({', '.join(planner_choices())}); default {DEFAULT_SETTING['planner']} "
        f"(--paper: {PAPER_SETTING['planner']})"))
    candidates: int | None = option(None, parse=count(1, 10_000_000), help=(
        f"default {DEFAULT_SETTING['candidates']} (--paper: {PAPER_SETTING['candidates']})"))
    iterations: int = option(4, parse=count(1, 1000))
    horizon: int | None = option(None, parse=count(1, 10_000),
                                 help="high-level steps (default: the env's, zones 24, maniskill 6)")
    episode_steps: int | None = option(None, parse=count(1, 100_000), metavar="N", help=(
        "high-level steps an episode runs (default: --horizon, or the formula's horizon where it is longer); above "
        "--horizon the episode runs by receding horizon: plans of --horizon steps, re-planned after every step"))
    tau: int | None = option(None, parse=count(1, 100_000),
                             help="low-level steps per skill (default: the env's, zones 100, maniskill 50)")
    closed_loop: bool | None = option(None, flag=("--closed-loop", "--open-loop"),
                                      help=("re-plan after every high-level step", "execute the first plan"))
    between_samples: str | None = option(None, choices=BETWEEN_SAMPLES, help=(
        "tighten (default): plan on the formula tightened so that a plan satisfied on the high-level samples is "
        "satisfied between them (every deadline checked at every instant of a window loses one step); samples "
        "(--paper): the formula on the samples only"))
    avoid: str | None = option(None, choices=AVOID_MODES, help=(
        "formula: each goal's option avoids what the formula keeps away from (default with reach-avoid skills); "
        "search: the planner picks avoid sets too; none: reach only (the paper)"))
    shield: float | str | None = option(None, parse=shield_option, metavar="V|off", help=(
        "value shield at execution: retreat while an avoided colour's value exceeds V and the goal's (default: the "
        "skills' own, 0.5 for the default ZoneEnv skills, none for the paper's; off: none)"))
    detour: bool = option(True, flag="--no-detour", help=(
        "ManiSkill: options with avoid sets push straight to their disc (default: around the avoided discs in the "
        "way, by a waypoint)"))
    switch_penalty: float | None = option(None, parse=number(0.0, None), metavar="C", help=(
        f"planner tie-break: score minus C per change of option (default {DEFAULT_SETTING['switch_penalty']}, "
        "--paper 0)"))
    sticky: float | None = option(None, parse=number(0.0, 1.0, open_high=True), metavar="P", help=(
        f"half of the first candidates repeat their previous option with probability P per step (default "
        f"{DEFAULT_SETTING['sticky']}, --paper 0)"))
    paper: bool = option(False, help=(
        "the paper's configuration: its reach skills and 2x1024 dynamics, random shooting 10k, open loop, no avoid "
        "sets, eps 0.9 / 0.2"))
    seed: int = option(0)
    dtype: str = option("auto", choices=DTYPES, help=(
        "model inference: auto (default; bfloat16 where it measures >= 1.25x faster here, else float32; the JSON "
        "records which), float32 or bfloat16"))
    on_reach: str | None = option(None, choices=("continue", "hold"), help="SkillEnv on_reach (default: the env's)")
    env: str | EnvContract | None = option(None, parse=env_option, metavar="ENV", help=env_help(
        "whose shipped skills and dynamics to use: {names} or package.module:attribute (an EnvContract) (default: "
        "the --skills' env, else zones)"))
    skills: str | None = option(None)
    dynamics: str | None = option(None)
    trajectories: str | None = option(None, metavar="PATH", help=(
        "write the physical trace (torch.save dict, the format of evaluate --trajectories) here"))
    device: str = option("cpu", parse=device_option, metavar="DEVICE",
                         help=device_help("the skills, the dynamics, the planner and the env"))


@dataclass
class EvaluateConfig(PlanningOptions):
    """Options of an evaluation.

    Attributes:
        task: ``phi1``, ``phi2``, ``phi3`` or a template over roles i, j, k.
        episodes: episodes (random layouts and colours).
        planner: ``rs`` (the paper's random shooting), ``cem``, ``mppi``, ``exhaustive`` (all ``k ** H``
            sequences: small horizons only), ``grad`` (gradient ascent on relaxed sequences), a name added with
            :func:`~torchrl_stl.modules.planners.register_planner`, or ``vfs`` (the paper's VFS
            baseline: random shooting on the MSE to a reference trajectory). ``None``: the default
            setting's (:data:`DEFAULT_SETTING`, or :data:`PAPER_SETTING` with ``paper``).
        candidates: candidate sequences per plan (the paper: 10,000; ``None``: the setting's).
        iterations: CEM / MPPI refits (the candidates are split over them).
        horizon: high-level steps one plan covers (``None``: the env's default; ZoneEnv 24 as the paper,
            ManiSkill 6).
        episode_steps: high-level steps an episode runs (``None``: ``horizon``, or the formula's horizon
            where it is longer). Above ``horizon`` the episode runs by receding horizon: every plan
            covers ``horizon`` steps, scored with the realised prefix on what is due within it
            (:meth:`~torchrl_stl.stl.Formula.robustness` ``pending``), re-planned after every step
            (closed loop); the verdict is the plan that reaches the episode's end, on the whole formula.
        tau: low-level steps per skill (``None``: the env's; ZoneEnv 100 as the paper, ManiSkill 50).
        closed_loop: re-plan after every high-level step (``None``: the setting's).
        between_samples: what a plan must satisfy between the high-level samples (``BETWEEN_SAMPLES``):
            ``"tighten"`` (the default setting's) plans on the formula tightened for the sampling
            (:meth:`~torchrl_stl.stl.Formula.tighten_for_sampling`: every deadline checked at every
            instant of a window loses one step), so that a plan satisfied on the samples is satisfied
            between them; ``"samples"`` (the paper's) on the formula at the samples only. The verdict
            is the planned formula's.
        avoid: how the options avoid (``recipes.loading.AVOID_MODES``): ``"formula"`` (each goal's
            option avoids the colours the formula keeps away from), ``"search"`` (the planner
            searches every (goal, avoid set) option) or ``"none"`` (reach only: the paper).
            ``None``: the setting's, or ``"none"`` for skills that cannot avoid.
        shield: a value shield at execution (SkillEnv ``shield``: GCRL-LTL's rule) with this
            threshold; lets the paper's reach skills execute avoid sets. ``None``: the skills' own
            default (the default ZoneEnv skills: 0.5), ``"off"``: none.
        detour: options with avoid sets push around the avoided discs in the way (SkillEnv
            ``detour``; ManiSkill only, where the push skills take goal positions). ``False``: straight.
        switch_penalty: the planners' tie-break per change of option (``SkillSequencePlanner``;
            ``None``: the setting's).
        sticky: half of the planners' first candidates repeat their previous option with this
            probability per step (``SkillSequencePlanner``; ``None``: the setting's).
        paper: the paper's configuration: its reach skills and 2 x 1024 dynamics (unless
            ``skills`` / ``dynamics`` are given), and :data:`PAPER_SETTING` for the fields left ``None``.
        eps_reach, eps_avoid: predicate thresholds (``None``: the env's; ZoneEnv 0.9 / 0.2 as the paper,
            ManiSkill 0.9 / 0.7).
        seed: seed of layouts, colours and planners.
        batch: episodes per planning batch (``None``: the env's; ManiSkill's CPU backend runs 1).
        on_reach: SkillEnv ``on_reach`` (``None``: the env's; ManiSkill holds the cube in the disc).
        env: the low-level env: a registered name (``zones``, ``maniskill``, or one added with
            :func:`~torchrl_stl.envs.register_env`), an entry point ``package.module:attribute`` or an
            :class:`~torchrl_stl.envs.EnvContract`. Whose shipped assets to use when ``skills`` /
            ``dynamics`` are not given (``None``: zones); with ``skills``, the env they run in
            (``None``: the one they were trained for). Results record its name.
        dtype: ``float32`` or ``bfloat16`` model inference, or ``auto`` (the faster of the two on
            this machine, measured once: :mod:`~torchrl_stl.modules.planners.precision`; results record
            the one used).
        chunk_rows: rows (episodes x candidates) rolled out at once.
        skills, dynamics: asset folders (default: the shipped ones).
        trajectories: write the physical traces here (``torch.save``, keys :data:`TRAJECTORY_KEYS`);
            the folder must exist (checked before the run).
        device: where the skills, the dynamics, the planner and the env run (``"cpu"``, ``"cuda"``,
            ``"cuda:N"`` or ``"auto"``: :func:`~torchrl_stl.recipes.common.resolve_device`); ManiSkill
            on CUDA runs its GPU simulator (``physx_cuda``). Results are the same JSON wherever they run.
    """

    planner: str | None = option(None, choices=lambda: planner_choices(baseline=True), help=lambda: (
        f"one of the registered planners ({', '.join(planner_choices())}) or vfs (the paper's VFS baseline: rs on the "
        f"MSE to a reference VFS trajectory); default {DEFAULT_SETTING['planner']} (--paper: "
        f"{PAPER_SETTING['planner']})"))
    skills: str | None = option(None, help="skills folder (--planner ltl2action: the policy folder, default the "
                                           "shipped one)")
    trajectories: str | None = option(None, metavar="PATH", help=(
        "write the physical traces (torch.save dict: regions, position, layout, roles, ...) here"))
    task: str = option("phi1", help="phi1 | phi2 | phi3 | a template over roles i, j, k")
    episodes: int = option(100, parse=count(1, 1_000_000))
    eps_reach: float | None = option(None, parse=number(0.0, 1.0), help="reach threshold (default: the env's, 0.9)")
    eps_avoid: float | None = option(None, parse=number(0.0, 1.0),
                                     help="avoid threshold (default: the env's, zones 0.2, maniskill 0.7)")
    batch: int | None = option(None, parse=count(1, 100_000), help="episodes per planning batch (default: the env's)")
    chunk_rows: int = 200_000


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
    batches = draw_batches(cfg, run.skills.k)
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


