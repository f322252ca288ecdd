"""Planners from a config: the planning setting a run starts from, the planner a recipe plans with
(a registered name, a factory or a ready object) and a planner built from a name or a factory for one
batch of episodes (:func:`make_planner`)."""

from __future__ import annotations

import dataclasses

import torch
from torchrl.modules.planners import MPCPlannerBase

from ...devices import resolve_device
from .precision import resolve_dtype
from .protocol import check_planner, implements
from .registry import call_factory, get_planner, name_of, planner_names

__all__ = ["make_planner", "planner_choices", "resolve_planner", "resolve_setting", "choose_planner", "AUTO",
           "DEFAULT_SETTING", "PAPER_SETTING"]

AUTO = "auto"  # the default planner: chosen once the dynamics and the options are known (choose_planner)
# the most sequences the auto choice scores with the chance planner: 4,096 sequences cost about
# 4,096 x 33 + 32 x 1,024 = 168k sampled trajectories per plan, ten times CEM's 4 x 4,000 rollouts
AUTO_CHANCE_SEQUENCES = 4096

# The settings of ``plan`` / ``evaluate`` for the fields left None: the measured best (docs/RESULTS.md,
# "The robot does what the formula says", "Any formula the user writes") and the paper's (random
# shooting 10k, open loop, reach only).
DEFAULT_SETTING = {"planner": AUTO, "candidates": 4000, "closed_loop": False, "avoid": None, "switch_penalty": 1e-3,
                   "sticky": 0.9, "between_samples": "tighten"}
PAPER_SETTING = {"planner": "rs", "candidates": 10_000, "closed_loop": False, "avoid": "none", "switch_penalty": 0.0,
                 "sticky": 0.0, "between_samples": "samples"}


def planner_choices(*, baseline: bool = False) -> list[str]:
    """The ``--planner`` choices: the registered planner names
    (:func:`~torchrl_stl.modules.planners.register_planner`), and the baselines ``vfs`` and
    ``ltl2action`` (:mod:`~torchrl_stl.recipes.evaluate_ltl2action`) and ``deepltl``
    (:mod:`~torchrl_stl.recipes.evaluate_deepltl`) with ``baseline``."""
    return [AUTO] + planner_names() + (["vfs", "ltl2action", "deepltl"] if baseline else [])


def choose_planner(dynamics, n_choices: int, horizon: int) -> tuple[str, str]:
    """What the default planner (``"auto"``) is for a setup: ``(name, why)``.

    ``"chance"`` (:class:`~torchrl_stl.modules.planners.ChancePlanner`: every sequence scored by
    its chance of satisfying the formula under the model's held-out errors) where the dynamics
    carry held-out errors and the ``n_choices ** horizon`` sequences are few enough to score them
    all per episode at about ten times CEM's cost (at most 4,096: ManiSkill's 4 goals over 6 steps);
    else ``"cem"`` (the categorical CEM on the mean prediction's robustness: ZoneEnv's 4 goals over
    24 steps are far too many sequences). ``--planner chance`` scores up to 20,000. The chance
    planner is the better one where an option's outcome is two-valued (a push lands or misses):
    the plan most robust on the mean prediction is then not the likeliest.

    Examples:
        >>> from torchrl_stl.modules import VFSDynamics
        >>> choose_planner(VFSDynamics(4, hidden=(8,)), 4, 6)[0]  # no held-out errors
        'cem'
    """
    if getattr(dynamics, "errors", None) is None:
        return "cem", "auto: cem (the dynamics have no held-out errors for the chance planner)"
    n = int(n_choices) ** int(horizon)
    if n > AUTO_CHANCE_SEQUENCES:
        return "cem", (f"auto: cem ({n_choices} options over {horizon} steps are {n:,} sequences, more than the "
                       f"{AUTO_CHANCE_SEQUENCES:,} the chance planner scores by default)")
    return "chance", (f"auto: chance (dynamics with held-out errors; {n_choices} options over {horizon} steps are "
                      f"{n:,} sequences, all scored)")


def make_planner(planner, env, objective, *, candidates: int, horizon: int, iterations: int = 4, seed: int = 0,
                 dtype: torch.dtype | None = None, chunk_size: int = 10_000, choices: torch.Tensor | None = None,
                 switch_penalty: float = 0.0, sticky: float = 0.0, batch: int | None = None):
    """A planner from a registered name or a factory, searching over ``choices``.

    Args:
        planner: a registered name (``rs``, ``cem``, ``mppi``, ``exhaustive``, ``grad``, ``chance``, or
            one added with :func:`~torchrl_stl.modules.planners.register_planner`; ``vfs`` is ``rs``;
            ``"auto"`` is :func:`choose_planner`'s choice for ``env.dynamics`` over the ``choices``
            (every action where ``None``) and ``horizon``), or a factory
            ``(env, objective, **options) -> planner`` (a planner class whose ``__init__`` takes them
            too), called with the options below that its signature names (all with ``**kwargs``).
        env: the model env.
        objective: ``traj [B, N, T, k] -> [B, N]``.
        candidates: passed as ``num_candidates``.
        horizon, iterations, seed, dtype, chunk_size, choices, switch_penalty, sticky: the planner
            options (see :class:`~torchrl_stl.modules.planners.SkillSequencePlanner`).
        batch: episodes planned at once (for factories that want it).

    Returns:
        The planner (checked against :class:`~torchrl_stl.modules.planners.Planner`).
    """
    if planner == AUTO:  # chosen here from the model env's dynamics and the choices' count
        n_choices = int(choices.shape[-1]) if choices is not None else int(env.action_spec.shape[-1])
        planner = choose_planner(env.dynamics, n_choices, horizon)[0]
    if isinstance(planner, str):
        factory = get_planner("rs" if planner == "vfs" else planner)
    elif callable(planner):
        factory = planner
    else:
        raise TypeError(f"planner must be a registered name or a factory, got {type(planner).__name__}")
    out = call_factory(factory, env, objective, horizon=horizon, num_candidates=candidates, iterations=iterations,
                       seed=seed, dtype=dtype, chunk_size=chunk_size, choices=choices,
                       switch_penalty=switch_penalty, sticky=sticky, batch=batch)
    check_planner(out)
    return out


def resolve_setting(cfg):
    """``cfg`` with its ``None`` planner / candidates / closed_loop / avoid filled from
    :data:`DEFAULT_SETTING` (or :data:`PAPER_SETTING` with ``cfg.paper``)."""
    setting = PAPER_SETTING if cfg.paper else DEFAULT_SETTING
    return dataclasses.replace(cfg, **{key: val for key, val in setting.items() if getattr(cfg, key) is None})


def resolve_planner(cfg, planner=None, *, allow_vfs: bool = False):
    """What a recipe plans with: ``cfg`` resolved (:func:`resolve_setting`, device, dtype) with
    its ``planner`` field naming it, and either a factory (name or callable) or a ready planner object.

    Args:
        cfg: a :class:`~torchrl_stl.recipes.evaluation.PlanningOptions` config.
        planner: ``None`` (``cfg.planner``); a registered name (replaces ``cfg.planner``); a
            factory (a callable or a planner class, see :func:`make_planner`),
            named by its registered name or its ``__name__``; or a ready planner object (a
            :class:`~torchrl_stl.modules.planners.RetargetablePlanner`), named by its class.
        allow_vfs: ``"vfs"`` (the paper's VFS baseline, evaluate only) is a known name.

    Returns:
        ``(cfg, factory, ready)``: exactly one of ``factory`` and ``ready`` is not ``None``.
    """
    device = resolve_device(cfg.device)
    # "auto": the faster one on this device, recorded
    cfg = dataclasses.replace(cfg, dtype=resolve_dtype(cfg.dtype, device.type), device=str(device))
    if planner is None or isinstance(planner, str):
        cfg = resolve_setting(cfg if planner is None else dataclasses.replace(cfg, planner=planner))
        if cfg.planner != AUTO and (cfg.planner != "vfs" or not allow_vfs):
            get_planner(cfg.planner)  # unknown names fail before the assets load
        return cfg, cfg.planner, None
    if not isinstance(planner, type) and (implements(planner, "plan") or isinstance(planner, MPCPlannerBase)):
        check_planner(planner, need_set_objective=True)
        return resolve_setting(dataclasses.replace(cfg, planner=type(planner).__name__)), None, planner
    if callable(planner):
        label = name_of(planner) or getattr(planner, "__name__", type(planner).__name__)
        return resolve_setting(dataclasses.replace(cfg, planner=label)), planner, None
    raise TypeError(f"planner must be a registered name, a factory or a planner object, got {type(planner).__name__}")
