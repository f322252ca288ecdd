"""The recipes' configs: one typed dataclass per recipe, its fields declared with
:func:`torchrl_stl.configs.option` (the command line's flags are derived from them, a value is
checked the same way from a flag, a ``--config`` file or Python).

Each recipe module imports its config from here (``torchrl_stl.recipes.evaluation.EvaluateConfig``
and ``torchrl_stl.recipes.EvaluateConfig`` are this module's class).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..baselines.deepltl import CURRICULA
from ..configs import count, number, option, widths
from ..envs.contract import EnvContract
from ..envs.maniskill.pixel_skills import ENCODERS
from ..modules.planners.factory import DEFAULT_SETTING, PAPER_SETTING, planner_choices
from ..modules.planners.precision import DTYPES
from ..setup import (
    AVOID_MODES,
    BETWEEN_SAMPLES,
)
from .common import (
    device_help,
    device_option,
    env_help,
    env_option,
    shield_option,
)

__all__ = ["PlanningOptions", "EvaluateConfig", "PlanConfig", "DemoConfig", "CollectConfig", "DynamicsTrainConfig",
           "SkillTrainConfig", "HERTrainConfig", "DistillConfig", "LTL2ActionConfig", "DeepLTLConfig", "HEADS"]

HEADS = ("direct", "scene")  # distill-pixels: what the student's head predicts (DistillConfig.head)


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
        avoid: how the options avoid (``torchrl_stl.setup.AVOID_MODES``): ``"formula"`` (each goal's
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
    task: str = option("phi1", help="phi1 | phi2 | phi3 | a template over roles i, j, k (random regions per episode) | "
                                    "a formula over the region names (the same regions every episode)")
    episodes: int = option(100, parse=count(1, 1_000_000))
    eps_reach: float | None = option(None, parse=number(0.0, 1.0), help="reach threshold (default: the env's, 0.9)")
    eps_avoid: float | None = option(None, parse=number(0.0, 1.0),
                                     help="avoid threshold (default: the env's, zones 0.2, maniskill 0.7)")
    batch: int | None = option(None, parse=count(1, 100_000), help="episodes per planning batch (default: the env's)")
    chunk_rows: int = 200_000


@dataclass
class PlanConfig(PlanningOptions):
    """Options of ``plan``: the formula, a ManiSkill render path, and the options it shares with
    ``evaluate`` (:class:`~torchrl_stl.recipes.evaluation.PlanningOptions`, documented on
    :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig`; ``trajectories`` writes the one episode
    in evaluate's format, E = 1, roles -1)."""

    formula: str = option("F[0,2] G[0,5] (red > 0.9)", flag="formula",
                          help='e.g. "F[0,3] (red > 0.9 & F[0,3] (black > 0.9))"')
    render: str | None = option(None, help="ManiSkill: write the final camera frame here (PNG)")


@dataclass
class DemoConfig:
    """Options of the demo.

    Attributes:
        planner: a registered planner name (``cem``, ``mppi``, ``rs``, ... see
            :func:`~torchrl_stl.modules.planners.register_planner`; ``None``: the default setting's,
            see :data:`~torchrl_stl.recipes.evaluation.DEFAULT_SETTING`).
        candidates: candidate sequences per plan (``None``: the setting's).
        closed_loop: re-plan after every high-level step (``None``: closed loop, which did better on
            these tight time windows, docs/RESULTS.md; with ``paper`` open loop).
        paper: the paper's configuration (its reach skills and dynamics, random shooting, open loop).
        avoid: how the options avoid (``formula``, ``search``, ``none``; ``None``: the setting's).
        seed: layout seed of the first case (case n, repeat r uses ``seed + n + 100 * r``).
        seeds: layouts per case; with more than one, the demo reports each case's ground-truth
            task success rate (the formula on the physical trace) over them.
        out: folder for the figures and ``demo.json``.
        plot: write the figures (of the first layout of each case).
    """

    planner: str | None = option(None, choices=lambda: planner_choices(), help=lambda: (
        f"one of the registered planners ({', '.join(planner_choices())}); default: the default setting's "
        f"({DEFAULT_SETTING['planner']}: chosen per setup)"))
    candidates: int | None = option(None, parse=count(1, 10_000_000))
    closed_loop: bool | None = option(None, flag=("--closed-loop", "--open-loop"), help=(
        "re-plan after every high-level step (the default, except with --paper)", "plan once, as the paper"))
    paper: bool = option(False, help="the paper's configuration (reach skills, rs 10k, open loop)")
    avoid: str | None = option(None, choices=AVOID_MODES, help="how the options avoid (see evaluate --help)")
    seed: int = option(0)
    seeds: int = option(1, parse=count(1, 100_000),
                        help="layouts per case; > 1 reports each case's ground-truth task success rate")
    out: str = option("out/demo", help="output folder (figures, JSON)")
    plot: bool = option(True, flag="--no-plot")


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


@dataclass
class DynamicsTrainConfig:
    """Options of dynamics training.

    Attributes:
        hidden: hidden widths (the paper: 1024, 1024).
        ensemble: ensemble members.
        lr: Adam learning rate.
        weight_decay: AdamW weight decay.
        batch_size: minibatch size.
        max_epochs: epoch budget.
        patience: epochs without held-out improvement before stopping.
        val_fraction: fraction of episodes held out.
        seed: seed of the split, the init and the minibatches.
        threads: torch threads (a resumed run is bit-identical only with the same number).
        save_dtype: dtype of the saved weights (``"float32"`` or ``"bfloat16"``).
        checkpoint_every: epochs between writes of ``checkpoint.pt`` (and always at the end).
        stop_after_epochs: pause once this many epochs are done (checkpoint written, no model
            saved; ``--resume`` continues), e.g. to train in time slices; ``None``: never.
        loss: ``"mse"`` (the paper's: the model predicts the mean next VFS) or ``"l1"`` (the median).
            Where a skill's outcome is two-valued (the cube reaches the disc, V = 1, or not) the
            mean lies between them, below a reach threshold of 0.9 however often the push succeeds;
            the median is the likelier outcome. The held-out score that picks the best epoch is the
            same loss; ``val_one_step_mse`` is reported either way.
        error_folds: how the held-out one-step errors saved with the model
            (:class:`~torchrl_stl.modules.DynamicsErrors`: the plans' success probabilities) are
            measured. ``0``: on the validation split (few transitions on a small dataset); ``K >= 2``:
            cross-fitted, ``K`` more models of the same settings, each trained for the best epoch's
            number of epochs on all episodes but one of ``K`` folds, measured on that fold, so every
            transition gives one error (``K`` times the training cost).
        device: where the network and the data sit while training (``"cpu"``, ``"cuda"``,
            ``"cuda:N"``, ``"auto"``); the initial weights and the minibatch order are drawn on the
            CPU, so only the arithmetic differs between devices; the model is saved on the CPU.
    """

    hidden: tuple = option((1024, 1024), parse=widths, help="comma-separated hidden widths, e.g. 1024,1024")
    ensemble: int = option(1, parse=count(1, 1000))
    lr: float = 1e-3
    weight_decay: float = 1e-5
    batch_size: int = 512
    max_epochs: int = option(200, parse=count(1))
    patience: int = 15
    val_fraction: float = 0.1
    seed: int = option(0, help="seed of the split, the init and the minibatches (default {default})")
    threads: int = 2
    save_dtype: str = "float32"
    checkpoint_every: int = 1
    stop_after_epochs: int | None = None
    loss: str = option("mse", choices=("mse", "l1"), help=(
        "mse (default: the mean next VFS) or l1 (the median: the likelier of a push's outcomes)"))
    error_folds: int = option(0, metavar="K", help=(
        "measure the held-out errors behind the plans' success probabilities on every transition, with K >= 2 "
        "cross-fitted models (K times the training cost); default 0: on the validation split"))
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=device_help("the network and the data"))


@dataclass
class SkillTrainConfig:
    """PPO skill training configuration (fields mirror the pieces they configure).

    Attributes:
        num_envs: parallel ZoneEnvs in the collector.
        rollout: steps per env per batch (``frames_per_batch = num_envs * rollout``).
        total_frames: environment steps to train for.
        max_steps: training episode time limit (truncation).
        gamma: discount; V ~ gamma ** (steps to reach), so it fixes what a value threshold means.
        lmbda: GAE lambda.
        lr: Adam learning rate (linearly annealed to 0 when ``anneal_lr``).
        epochs: PPO epochs per batch.
        minibatch: PPO minibatch size (at most a batch, ``num_envs * rollout``).
        clip: PPO clip epsilon.
        entropy: entropy bonus coefficient.
        critic_coeff: critic loss weight.
        max_grad_norm: gradient clipping.
        hidden: hidden widths of actor and critic.
        activation: activation of actor and critic.
        goal_lidar: also feed the goal colour's lidar to the networks (SkillLibrary ``goal_select``).
        anneal_lr: anneal the learning rate linearly.
        eval_every: batches between deterministic evaluations (0: only at the end).
        eval_episodes: episodes per skill per evaluation.
        eval_max_steps: low-level steps an evaluation episode may take.
        early_stop_success: stop once the worst skill's evaluation success reaches this on two
            evaluations in a row (``None``: train for ``total_frames``).
        checkpoint_every: batches between checkpoints (``>= 1``; and always at the end).
        seed: seed of env, networks and sampling.
        threads: torch intra-op threads.
        logger: TorchRL logger backend (``"csv"``, ``"tensorboard"`` or ``""``).
        avoid_prob: ``> 0`` trains reach-avoid options (ZoneEnv ``avoid="random"``): each non-goal
            colour is avoided with this probability per episode, entering one ends the episode as
            a failure, and the networks read the avoid set (``SkillLibrary(avoid_conditioned=True)``).
        inside_value: the library's value is 1 inside a goal zone (``SkillLibrary(inside_threshold=...)``,
            from the lidar), so ``V_i > eps_reach`` at a sample means "in a zone of colour i".
        init_from: a skills folder (or run folder) to warm-start from: its weights, with zeros for
            the inputs it lacks (``SkillLibrary.init_from``); the networks' sizes must match.
        defaults: execution defaults stored with the skills (``meta["defaults"]``; e.g.
            ``{"on_reach": "hold", "eps_avoid": 0.9}``): ``plan`` / ``evaluate`` / ``collect`` use them
            in place of the env's (``torchrl_stl.setup.resolve``).
        collector: ``"single"`` (TorchRL's ``Collector`` over one batched env in this process) or
            ``"ray"`` (TorchRL's ``RayCollector``: ``workers`` processes, each with a batched env of
            ``num_envs / workers``, the policy's weights pushed to them after every update; the
            ``distributed`` extra). A resumed ``"ray"`` run starts its episodes afresh.
        workers: collection workers of ``collector="ray"``.
        ray_address: a Ray cluster to join (``None``: a local instance of ``workers`` CPUs).
        env_name: the low-level env: ``"zones"`` (ZoneEnv) or ``"maniskill"`` (PushCubeToZones-v1).
        env: extra keyword arguments of that env (ZoneEnv: num_bins, colors, yaw_model, ...).
        shaping: envs trained through a :class:`~torchrl_stl.envs.RegionGoalEnv` (no goal mode of
            their own): potential-based shaping of the reward by the goal region's signal
            (``RegionGoalEnv(shaping=...)``, with ``gamma``); 0: sparse reward only.
        device: where the env, the networks and the PPO updates run (``"cpu"``, ``"cuda"``,
            ``"cuda:N"``, ``"auto"``; the single collector only). The initial weights are drawn on the
            CPU; a run may resume on another device (its last bits then differ).
    """

    num_envs: int = option(1024, parse=count(1, 100_000))
    rollout: int = 64
    total_frames: int = option(20_000_000, parse=count(1))
    max_steps: int = 500
    gamma: float = 0.99
    lmbda: float = 0.95
    lr: float = 3e-4
    epochs: int = 4
    minibatch: int = 8192
    clip: float = 0.2
    entropy: float = 1e-3
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple = (256, 256)
    activation: str = "tanh"
    goal_lidar: bool = True
    anneal_lr: bool = True
    eval_every: int = 10
    eval_episodes: int = 256
    eval_max_steps: int = 500
    early_stop_success: float | None = option(None, parse=number(0.0, 1.0), help=(
        "stop when the worst skill's eval success reaches this twice in a row"))
    checkpoint_every: int = 5
    seed: int = option(0)
    threads: int = 2
    logger: str = option("csv", help="csv (default), tensorboard, or '' for none")
    avoid_prob: float = 0.0
    inside_value: bool = False
    init_from: str | None = None
    defaults: dict = field(default_factory=dict)
    collector: str = option("single", choices=("single", "ray"), help=(
        "ppo: single (default: one process) or ray (TorchRL's RayCollector; the distributed extra)"))
    workers: int = option(2, parse=count(1, 10_000), help=(
        "ppo with --collector ray: collection workers (default 2); her: simulator workers that play the episodes "
        "while this process learns (default: none, one process)"))
    ray_address: str | None = option(None, metavar="ADDR", help=(
        "with --collector ray or her --workers: join this Ray cluster (default: a local instance)"))
    env_name: str = option("zones", flag="--env", parse=env_option, metavar="ENV", help=env_help(
        "low-level env: {names} or package.module:attribute (an EnvContract; trained on its RegionGoalEnv where it "
        "has no goal mode of its own) (default zones)"))
    env: dict = field(default_factory=dict)
    shaping: float = 0.0
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=(
        "ppo: where the env, the networks and the updates run: cpu | cuda | cuda:N | auto (default: the config's, "
        "else cpu)"))


    def __post_init__(self):
        if self.collector not in ("single", "ray"):
            raise ValueError(f"collector must be 'single' or 'ray', got {self.collector!r}")
        if self.collector == "ray":
            if not (isinstance(self.workers, int) and self.workers >= 1):
                raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
            if self.num_envs % self.workers:
                raise ValueError(f"num_envs = {self.num_envs} must be a multiple of workers = {self.workers} "
                                 f"(each worker runs num_envs / workers envs)")
            if str(self.device) != "cpu":
                raise ValueError(f"device {self.device!r}: the ray collector's workers run on the CPU; use "
                                 f"collector 'single' on a GPU")


@dataclass
class HERTrainConfig:
    """TD3 + HER training configuration.

    Attributes:
        total_frames: environment steps to train for.
        max_steps: training episode length (time limit, truncation).
        gamma: discount; V ~ gamma ** (steps to push the cube into the disc).
        lr: Adam learning rate of actor, critics and V.
        batch: transitions per update.
        updates_per_step: gradient updates per environment step.
        warmup: uniformly random steps before learning starts.
        her_ratio: fraction of sampled transitions whose goal is relabeled to a later achieved cube position.
        noise: std of the Gaussian exploration noise.
        random_eps: probability of a uniformly random action.
        action_l2: penalty on the squared (pre-noise) actions, keeps the pusher smooth. Values here
            live in [0, 1] (HER's own 1.0 was for returns in [-50, 0]): keep it small or the
            cheapest policy, not moving, wins.
        polyak: the target networks' soft-update weight (TD3's ``tau``): after every actor update,
            ``target += polyak * (online - target)`` for the actor and both critics.
        policy_delay: critic updates per actor update (TD3).
        chain_prob: probability that an episode continues from where the previous one ended, with a
            new goal (a disc the cube is not in), as skills run in a SkillEnv: one after another.
        max_chain: episodes in a row without a reset at most.
        inside_fraction: extra share of each V batch with the cube already inside the goal disc,
            target 1 (the VFS meaning of "at the goal"; such states are terminal, so the critics
            never see them and V would be extrapolated there).
        hidden: hidden widths of all networks.
        activation: activation of all networks.
        capacity: transitions the episode store keeps (oldest episodes dropped).
        eval_every: frames between deterministic evaluations (``>= 0``; 0: only at the end).
        eval_episodes: episodes per skill per evaluation.
        early_stop_success: stop once the worst skill's evaluation success reaches this twice in a row.
        checkpoint_every: frames between checkpoints (``>= 1``; and always at the end).
        seed: seed of env, networks and sampling.
        threads: torch intra-op threads.
        logger: TorchRL logger backend (``"csv"``, ``"tensorboard"`` or ``""``).
        avoid_prob: ``> 0``: reach-avoid options (see the module docstring): each non-goal colour
            is avoided with this probability per episode; entering one fails the episode.
        workspace: the cube leaving ManiSkillZonesEnv's reachable box (``WORKSPACE``) fails the
            episode (value 0): the skill learns to keep the cube where it can push it back.
        avoid_aggregate: how the networks see the avoided discs (SkillLibrary's; ``"nearest"``).
        init_from: a skills folder (or run folder) to warm-start actor and V from (fresh runs only).
        critic_warmup: updates at the start that train the twin critics only (actor and V kept).
        anchor: weight of the actor's squared distance to the warm-started actor's action
            (:class:`~torchrl_stl.objectives.td3.GoalTD3`; 0: none).
        policy_lr: learning rate of actor and V (``None``: ``lr``; a warm start wants a lower one).
        env_name: the low-level env (``"maniskill"``).
        env: extra keyword arguments of that env.
        workers: ``0``: one process acts and learns, step by step. ``N >= 1``: N simulator
            processes (Ray actors; the ``distributed`` extra) play the episodes with the learner's
            latest weights while this process learns from them (:mod:`~torchrl_stl.recipes.her_workers`).
        worker_steps: environment steps a worker plays per call (whole episodes; the weights it acts
            with are at most two calls old).
        ray_address: a Ray cluster to join (``None``: a local instance of ``workers`` CPUs).
        obs_noise: ``> 0``: the actor sees the scene as a perception estimate would, its cube and
            disc positions off by Gaussian errors of this std (metres; :func:`~torchrl_stl.envs.
            maniskill.scene_noise`), while the critics and V read the true state (an asymmetric
            actor-critic): a skill that pushes well from a camera's estimate (the pixel skills act
            through the teacher on theirs). In the updates each sample draws its own error; while
            acting an episode keeps one and redraws it with probability ``obs_noise_switch`` per step
            (a camera's errors last).
        obs_noise_switch: see ``obs_noise``.
    """

    total_frames: int = option(400_000, parse=count(1))
    max_steps: int = 50
    gamma: float = 0.95
    lr: float = 1e-3
    batch: int = 128
    updates_per_step: float = 0.5
    warmup: int = 2_000
    her_ratio: float = 0.8
    noise: float = 0.2
    random_eps: float = 0.2
    action_l2: float = 0.02
    polyak: float = 0.05
    policy_delay: int = 2
    inside_fraction: float = 0.25
    chain_prob: float = 0.5
    max_chain: int = 3
    hidden: tuple = (256, 256)
    activation: str = "relu"
    capacity: int = 1_000_000
    eval_every: int = 20_000
    eval_episodes: int = 25
    early_stop_success: float | None = option(None, parse=number(0.0, 1.0))
    checkpoint_every: int = 10_000
    seed: int = option(0)
    threads: int = 1
    logger: str = option("csv")
    avoid_prob: float = 0.0
    workspace: bool = False
    avoid_aggregate: str = "nearest"
    init_from: str | None = None
    critic_warmup: int = 0
    anchor: float = 0.0
    policy_lr: float | None = None
    env_name: str = option("maniskill", flag="--env", parse=env_option, metavar="ENV")
    env: dict = field(default_factory=dict)
    workers: int = option(0, parse=count(0, 10_000))
    worker_steps: int = 200
    ray_address: str | None = option(None, metavar="ADDR")
    obs_noise: float = 0.0
    obs_noise_switch: float = 0.05

    def __post_init__(self):
        if not (isinstance(self.workers, int) and 0 <= self.workers):
            raise ValueError(f"workers must be an integer >= 0, got {self.workers!r}")
        if not (isinstance(self.worker_steps, int) and self.worker_steps >= 1):
            raise ValueError(f"worker_steps must be an integer >= 1, got {self.worker_steps!r}")
        if self.ray_address and not self.workers:
            raise ValueError("ray_address needs workers >= 1")
        if not (self.obs_noise >= 0 and 0 <= self.obs_noise_switch <= 1):
            raise ValueError(f"obs_noise must be >= 0 and obs_noise_switch in [0, 1], got {self.obs_noise!r}, "
                             f"{self.obs_noise_switch!r}")
        if self.obs_noise and not (self.avoid_prob > 0 or self.workspace):
            raise ValueError("obs_noise needs the reach-avoid layout (avoid_prob > 0 or workspace), where every "
                             "disc keeps its block")


@dataclass
class DistillConfig:
    """Options of :func:`distill_pixels` (``configs/maniskill_pixels.json`` holds the shipped run's)."""

    teacher: str | None = option(None, help="state-based reach-avoid skills (default: the shipped ManiSkill ones)")
    init: str | None = None  # pixel skills folder whose weights start the student (a continued distillation)
    image_size: int = option(64, parse=count(16, 512), help="camera image side, pixels (default 64)")
    workers: int = option(2, parse=count(1, 4096), help=(
        "rendering processes (default 2); with --device cuda the envs of the one GPU simulator"))
    chunk_steps: int = 250  # steps per worker and chunk
    chunks: int = option(120, parse=count(1),  # total_frames = chunks * workers * chunk_steps
                         help="chunks of workers x chunk_steps frames")
    teacher_chunks: int = 8  # chunks where the teacher acts alone (beta = 1)
    beta_decay: float = 0.9  # beta per chunk after those
    beta_min: float = 0.0
    max_steps: int = 100  # episode length (relay: several pushes per episode)
    avoid_prob: float = 0.5
    workspace: bool = True
    updates_per_chunk: int = 150
    batch: int = 128
    lr: float = 3e-4
    head: str = "direct"  # "direct": learn actions and values outright; "scene": estimate the scene
    coords: bool = False  # CoordConv inputs (encoder "conv")
    encoder: str = "conv"  # "conv": convolutions and a linear layer; "keypoints": spatial-softmax keypoints (head "scene")
    action_weight: float = 1.0
    value_weight: float = 1.0
    scene_weight: float = 1.0  # head="scene" only
    keypoint_weight: float = 0.0  # encoder="keypoints": cross-entropy of each heat map against its object's place
    hold_backoff: float = 0.0  # head="scene": metres the hold backs the gripper off the cube (PixelSkillLibrary.hold_action)
    second_camera: bool = False  # encoder="keypoints": also read the corner camera's image (pixels_corner)
    shift: int = 4  # random-shift augmentation of the training images, pixels (0: none)
    channels: tuple = (32, 64, 64)
    kernels: tuple = (5, 3, 3)
    feature: int = 256
    hidden: tuple = (256, 256)
    seed: int = option(0)
    threads: int = 2  # learner threads (the command sets them)
    eval_every: int = 20  # chunks between evaluations of the student alone (0: only at the end)
    eval_episodes: int = 10  # per colour
    eval_max_steps: int = 50
    early_stop_success: float | None = None
    logger: str = "csv"
    env_name: str = "maniskill"
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=(  # "cuda": ManiSkill's GPU simulator
        "where the student, the teacher and the simulator run: cpu (default: the config's, else cpu; ParallelEnv "
        "rendering workers) or cuda (ManiSkill's GPU simulator and renderer)"))

    @property
    def env(self) -> dict:
        """The low-level env config of the student (its skills' ``meta["env"]``)."""
        extra = {"second_camera": True} if self.second_camera else {}
        return {"pixels": True, "image_size": int(self.image_size), **extra}

    @property
    def frames_per_chunk(self) -> int:
        return self.workers * self.chunk_steps

    @property
    def total_frames(self) -> int:
        return self.chunks * self.frames_per_chunk

    def validate(self) -> None:
        for name in ("image_size", "workers", "chunk_steps", "chunks", "max_steps", "updates_per_chunk", "batch",
                     "threads", "eval_episodes", "eval_max_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("beta_decay", "beta_min", "avoid_prob"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.image_size < 16:
            raise ValueError(f"image_size must be >= 16, got {self.image_size}")
        for name in ("action_weight", "value_weight", "scene_weight", "keypoint_weight", "hold_backoff"):
            if float(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {self.head!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        if self.encoder == "keypoints" and self.head != "scene":
            raise ValueError("encoder 'keypoints' feeds the scene head: set head to 'scene'")
        if self.second_camera and self.encoder != "keypoints":
            raise ValueError("second_camera feeds the keypoint scene head: set encoder to 'keypoints' (and head to 'scene')")

    def beta(self, chunk: int) -> float:
        """Probability that the teacher acts in chunk ``chunk``."""
        if chunk < self.teacher_chunks:
            return 1.0
        return max(self.beta_min, self.beta_decay ** (chunk - self.teacher_chunks + 1))


@dataclass
class LTL2ActionConfig:
    """LTL2Action training configuration (defaults: the original's PPO setting).

    Attributes:
        num_envs: parallel ZoneEnvs (``frames_per_batch = num_envs * rollout``; the original:
            16 processes x 4096 = 65,536 frames per update).
        rollout: steps per env per batch.
        total_frames: environment steps (the original: about 22 M).
        max_steps: episode time limit (the original: 1000), treated as terminal.
        gamma: discount (0.998).
        lmbda: GAE lambda (0.95).
        lr: Adam learning rate (3e-4, constant).
        epochs: PPO epochs per batch (10).
        minibatch: PPO minibatch size (2048; at most a batch, ``num_envs * rollout``).
        clip: PPO clip epsilon, also for the value (0.2).
        entropy: entropy bonus coefficient (0.003).
        critic_coeff: value loss weight (0.5).
        max_grad_norm: gradient clipping (0.5).
        normalize_advantage: normalise advantages per minibatch (the original: no).
        max_std: upper bound of the policy's std (``None``: the original's unbounded softplus; see
            :class:`~torchrl_stl.modules.ltl2action.GaussianHead`).
        encoder: ``"rgcn"`` (the original's default) or ``"gru"`` (the ablation).
        impl: the RGCN implementation (``"scatter"`` or ``"dense"``; same function).
        max_nodes: padding length of the formula trees.
        max_props: proposition slots of the fixed vocabulary (13, as the original's 22 columns).
        eval_every: batches between in-distribution evaluations (0: only at the end).
        eval_formulas: fresh sampler formulas (one episode each) per evaluation.
        final_eval_formulas: formulas of the evaluation written into the manifest.
        checkpoint_every: batches between checkpoints (and policy exports; ``>= 1``, and always at the end).
        seed: seed of env, sampler and networks.
        threads: torch intra-op threads.
        sampler: the task sampler (:data:`~torchrl_stl.ltl.SAMPLERS`): ``"until"`` (the original's
            ``!a U b`` / ``!c U (d & (!a U b))``) or ``"reach"`` (``F p``, one proposition).
        env: extra ZoneEnv keyword arguments (``num_bins``, ``yaw_model``, ...).
    """

    num_envs: int = 256
    rollout: int = 256
    total_frames: int = option(22_000_000)
    max_steps: int = 1000
    gamma: float = 0.998
    lmbda: float = 0.95
    lr: float = 3e-4
    epochs: int = 10
    minibatch: int = 2048
    clip: float = 0.2
    entropy: float = 0.003
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = False
    max_std: float | None = None
    encoder: str = "rgcn"
    impl: str = "scatter"
    max_nodes: int = 32
    max_props: int = 13
    eval_every: int = 10
    eval_formulas: int = 200
    final_eval_formulas: int = 200
    checkpoint_every: int = 2
    seed: int = option(0)
    threads: int = 1
    sampler: str = "until"
    env: dict = field(default_factory=dict)


@dataclass
class DeepLTLConfig:
    """DeepLTL training configuration (defaults: the original's zones setting).

    Attributes:
        num_envs: parallel ZoneEnvs (``frames_per_batch = num_envs * rollout``; the original: 16
            processes x 4096 steps = 65,536 frames per update).
        rollout: steps per env per batch.
        total_frames: environment steps (the original: 15 M).
        max_steps: episode time limit (the original: 1000), treated as terminal.
        gamma: discount (0.998).
        lmbda: GAE lambda (0.95).
        lr: Adam learning rate (3e-4, constant).
        adam_eps: Adam epsilon.
        epochs: PPO epochs per batch (10).
        minibatch: PPO minibatch size (2048; at most a batch).
        clip: PPO clip epsilon, also for the value (0.2).
        entropy: entropy bonus coefficient on the entropy averaged over the action dims, as the
            original (0.003; TorchRL's loss sums over the dims, so it is given ``entropy / action_dim``).
        critic_coeff: value loss weight (0.5).
        max_grad_norm: gradient clipping (0.5).
        normalize_advantage: normalise advantages per minibatch (the original: no).
        max_len: padded length of the sequences.
        curriculum: the curriculum (:data:`CURRICULA`): ``"zones"`` (DeepLTL's, its finite part) or
            ``"reach"`` (one stage of single reach tasks; tests, smoke runs).
        eval_every: batches between in-distribution evaluations (0: only at the end).
        eval_episodes: episodes (each a fresh task of the last stage and layout) per evaluation.
        final_eval_episodes: episodes of the evaluation written into the manifest.
        checkpoint_every: batches between checkpoints (and policy exports; ``>= 1``, and always at the end).
        seed: seed of env, curriculum and networks.
        threads: torch intra-op threads (set by the caller).
        env: extra ZoneEnv keyword arguments (``num_bins``, ``lidar_gain``, ...).
    """

    num_envs: int = option(16, parse=count(1, 100_000), help="parallel ZoneEnvs (default {default})")
    rollout: int = option(4096, parse=count(1, 10_000_000), help="steps per env per batch (default {default})")
    total_frames: int = option(15_000_000, parse=count(1), help="environment steps (default {default})")
    max_steps: int = option(1000, parse=count(1), help="episode time limit, treated as terminal (default {default})")
    gamma: float = option(0.998, parse=number(0.0, 1.0))
    lmbda: float = option(0.95, parse=number(0.0, 1.0))
    lr: float = option(3e-4, parse=number(0.0, 1.0))
    adam_eps: float = 1e-8
    epochs: int = option(10, parse=count(1, 1000))
    minibatch: int = option(2048, parse=count(1))
    clip: float = option(0.2, parse=number(0.0, 10.0))
    entropy: float = option(0.003, parse=number(0.0, 10.0))
    critic_coeff: float = option(0.5, parse=number(0.0, 100.0))
    max_grad_norm: float = option(0.5, parse=number(0.0, 1e6))
    normalize_advantage: bool = option(False, help="normalise advantages per minibatch (the original: no)")
    max_len: int = option(8, parse=count(1, 64), help="padded length of the sequences (default {default})")
    curriculum: str = option("zones", choices=tuple(CURRICULA), help="the curriculum (default {default})")
    eval_every: int = option(10, parse=count(0), help="batches between in-distribution evaluations (0: at the end)")
    eval_episodes: int = option(200, parse=count(1))
    final_eval_episodes: int = option(200, parse=count(1))
    checkpoint_every: int = option(2, parse=count(1), help="batches between checkpoints (default {default})")
    seed: int = option(0)
    threads: int = option(1, parse=count(1, 1024), help="torch intra-op threads (default {default})")
    env: dict = field(default_factory=dict)
