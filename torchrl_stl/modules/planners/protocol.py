"""The planner seam: what :func:`~torchrl_stl.execute.run_episodes` and the recipes need of a planner.

Any object with ``plan(vfs, *, prefix=None, horizon=None) -> Plan`` and ``reset()`` plans for
them (:class:`Planner`); it need not subclass :class:`SkillSequencePlanner`. A planner object
that the evaluate recipe reuses for every batch of episodes also takes
``set_objective(objective, *, choices=None)`` (:class:`RetargetablePlanner`).
"""

from __future__ import annotations

import inspect
from typing import Protocol, runtime_checkable

import torch

from .base import Plan

__all__ = ["Planner", "RetargetablePlanner", "check_planner", "implements"]


@runtime_checkable
class Planner(Protocol):
    """What executes plans: a skill-sequence planner over the VFS.

    ``isinstance(obj, Planner)`` only looks the names up; :func:`check_planner` is the check the
    library uses (it also catches attributes that a ``torchrl`` module forwards to its env).
    """

    def plan(self, vfs: torch.Tensor, *, prefix: torch.Tensor | None = None, horizon: int | None = None) -> Plan:
        """Plans from the current VFS.

        Args:
            vfs: ``[B, k]`` current VFS, one row per episode.
            prefix: ``[B, P, k]`` realised VFS so far, ending with the current one (closed loop), or ``None``.
            horizon: high-level steps to plan (closed loop: the remaining ones); ``None``: the planner's.

        Returns:
            A :class:`Plan`: ``skills [B, horizon]`` action indices of the high-level env,
            ``robustness [B]``, ``trajectory [B, horizon + 1, k]`` (the predicted VFS), ``evaluations``, ``time_s``.
        """
        ...

    def reset(self) -> None:
        """Called before every batch of episodes (forget warm starts and the like)."""
        ...


@runtime_checkable
class RetargetablePlanner(Planner, Protocol):
    """A :class:`Planner` that can be given a new objective: what the evaluate recipe needs of a
    ready planner object, since the objective (the role assignment) and the options it may pick
    change with every batch of episodes."""

    def set_objective(self, objective, *, choices: torch.Tensor | None = None) -> None:
        """Plans from now on for ``objective`` (``traj [B, N, T, k] -> [B, N]``), over the action
        indices ``choices`` (``[B, m]`` or ``[m]``; ``None``: every action)."""
        ...


def implements(obj, name: str) -> bool:
    """Whether ``obj`` has its own callable ``name``: defined by a class in its MRO (other than
    ``object``) or set on the instance; not found by a ``__getattr__`` fallback (a
    ``torchrl.modules.planners.MPCPlannerBase`` forwards unknown attributes to its env, whose
    ``reset`` would reset the model env instead of the planner). A class is not a planner object."""
    if isinstance(obj, type):
        return False
    for cls in type(obj).__mro__:
        if cls is object:
            continue
        if name in vars(cls):
            return callable(getattr(obj, name, None))
    own = getattr(obj, "__dict__", {})
    return name in own and callable(own[name])


def check_planner(obj, *, need_set_objective: bool = False) -> None:
    """Raises ``TypeError`` unless ``obj`` implements :class:`Planner` (and, with
    ``need_set_objective``, :class:`RetargetablePlanner`).

    Args:
        obj: the candidate planner.
        need_set_objective: also require ``set_objective(objective, *, choices=None)``.
    """
    if isinstance(obj, type):
        raise TypeError(f"{obj.__name__} is a class, not a planner object: build one (the recipes also take the "
                        f"class itself, as a factory)")
    need = ["plan", "reset"] + (["set_objective"] if need_set_objective else [])
    missing = [name for name in need if not implements(obj, name)]
    name = type(obj).__name__
    if missing:
        from torchrl.modules.planners import MPCPlannerBase

        hint = ""
        if isinstance(obj, MPCPlannerBase):
            hint = (f"; {name} is a torchrl MPCPlannerBase, whose unknown attributes (reset among them) are "
                    f"its model env's: define them on the class, or subclass "
                    f"torchrl_stl.modules.planners.SkillSequencePlanner")
        elif "set_objective" in missing and len(missing) == 1:
            hint = ("; evaluate reuses a planner object for every batch, whose objective and options differ: "
                    "give it set_objective(objective, *, choices=None), or pass a factory (e.g. the class) instead")
        sigs = {"plan": "plan(vfs, *, prefix=None, horizon=None) -> Plan", "reset": "reset()",
                "set_objective": "set_objective(objective, *, choices=None)"}
        raise TypeError(f"{name} is not a planner: it does not implement "
                        f"{', '.join(sigs[m] for m in missing)} (torchrl_stl.modules.planners.Planner){hint}")
    try:
        inspect.signature(obj.plan).bind(torch.empty(0), prefix=None, horizon=None)
    except TypeError:
        raise TypeError(f"{name}.plan must accept plan(vfs, *, prefix=None, horizon=None)") from None
    except ValueError:  # no signature (a builtin): trust it
        pass
