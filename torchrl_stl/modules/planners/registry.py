"""Planners by name: what ``make_planner`` and the CLI's ``--planner`` choices read.

A factory builds a planner for one batch of episodes::

    factory(env, objective, *, horizon, num_candidates, iterations, seed, dtype, chunk_size, choices,
            switch_penalty, sticky, batch) -> planner

``env`` is the model env (:class:`~torchrl_stl.envs.VFSWorldModelEnv`), ``objective`` scores
``traj [B, N, T, k] -> [B, N]``, ``choices`` are the action indices it may pick (``[B, m]``, or
``None``: all), ``batch`` the episodes planned at once. The recipes pass the keywords that the
factory's signature names (all of them where it takes ``**kwargs``); the planner it returns
implements :class:`~torchrl_stl.modules.planners.Planner`.
"""

from __future__ import annotations

import inspect
from typing import Callable

__all__ = ["PLANNERS", "register_planner", "planner_names", "get_planner", "planner_factory",
           "call_factory", "FACTORY_KEYWORDS"]

# name -> factory (see the module docstring); filled by register_planner (the built-ins below).
PLANNERS: dict[str, Callable] = {}

# The keywords the recipes pass a factory.
FACTORY_KEYWORDS = ("horizon", "num_candidates", "iterations", "seed", "dtype", "chunk_size", "choices",
                    "switch_penalty", "sticky", "batch")

# "vfs" (rs on another objective), "ltl2action" and "deepltl" (learned policies) are baselines of the
# evaluate recipe, not planners.
_RESERVED = ("vfs", "ltl2action", "deepltl")


def register_planner(name: str, factory: Callable, *, replace: bool = False) -> Callable:
    """Makes ``factory`` available as planner ``name`` (``make_planner``, the recipes, and the
    ``--planner`` choices of ``evaluate``, ``plan`` and ``demo`` in parsers built afterwards).

    Args:
        name: the planner's name (a CLI choice: no spaces).
        factory: ``(env, objective, **kwargs) -> planner`` (see the module docstring).
        replace: allow replacing a registered name.

    Returns:
        ``factory`` (so that it can decorate a function).
    """
    if not isinstance(name, str) or not name or any(c.isspace() for c in name) or name.startswith("-"):
        raise ValueError(f"a planner name must be a non-empty word, got {name!r}")
    if name in _RESERVED:
        raise ValueError(f"{name!r} is reserved (a baseline of evaluate)")
    if not callable(factory):
        raise TypeError(f"the factory of planner {name!r} is not callable: {factory!r}")
    if name in PLANNERS and not replace and PLANNERS[name] is not factory:
        raise ValueError(f"planner {name!r} is already registered; pass replace=True to replace it")
    PLANNERS[name] = factory
    return factory


def planner_names() -> list[str]:
    """The registered planner names, in registration order (the built-ins first)."""
    return list(PLANNERS)


def get_planner(name: str) -> Callable:
    """The factory registered as ``name``; ``ValueError`` (listing the names) if none is."""
    try:
        return PLANNERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown planner {name!r}; choose from {', '.join(planner_names())}") from None


def name_of(factory) -> str | None:
    """The name ``factory`` is registered under, if any."""
    return next((n for n, f in PLANNERS.items() if f is factory), None)


def planner_factory(cls, *, ignore: tuple[str, ...] = ("batch",)) -> Callable:
    """A factory for a planner class that takes ``(env, objective, **options)``: forwards every
    keyword but those in ``ignore`` (keywords the class does not take).

    Args:
        cls: the planner class (e.g. a :class:`SkillSequencePlanner` subclass).
        ignore: keywords dropped before calling ``cls``.

    Returns:
        The factory (its ``planner_class`` attribute is ``cls``).
    """
    ignore = tuple(ignore)

    def factory(env, objective, **kwargs):
        for key in ignore:
            kwargs.pop(key, None)
        return cls(env, objective, **kwargs)

    factory.__name__ = factory.__qualname__ = cls.__name__
    factory.__doc__ = f"Builds a :class:`{cls.__name__}` (ignores {', '.join(ignore) or 'nothing'})."
    factory.planner_class = cls
    return factory


def call_factory(factory: Callable, env, objective, **options):
    """Calls ``factory(env, objective, ...)`` with the ``options`` its signature names (all of them
    where it takes ``**kwargs``).

    Returns:
        What the factory returns.
    """
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no signature: pass everything
        return factory(env, objective, **options)
    if not any(p.kind is p.VAR_KEYWORD for p in params):
        names = {p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}
        options = {k: v for k, v in options.items() if k in names}
    return factory(env, objective, **options)


def _register_builtins() -> None:
    from .cem import CategoricalCEMPlanner
    from .chance import ChancePlanner
    from .exhaustive import ExhaustivePlanner
    from .gradient import GradientPlanner
    from .mppi import CategoricalMPPIPlanner
    from .random_shooting import RandomShootingPlanner

    register_planner("rs", planner_factory(RandomShootingPlanner, ignore=("batch", "iterations")))
    register_planner("cem", planner_factory(CategoricalCEMPlanner))
    register_planner("mppi", planner_factory(CategoricalMPPIPlanner))
    register_planner("exhaustive", planner_factory(ExhaustivePlanner, ignore=("batch", "iterations")))
    register_planner("grad", planner_factory(GradientPlanner, ignore=("batch", "iterations")))
    register_planner("chance", planner_factory(ChancePlanner, ignore=("batch", "iterations", "num_candidates")))


_register_builtins()
