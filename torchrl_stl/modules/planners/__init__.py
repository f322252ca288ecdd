"""Skill-sequence planners over a VFS model env (TorchRL ``MPCPlannerBase`` subclasses).

The search (random shooting, categorical CEM, categorical MPPI, exhaustive, gradient ascent on
relaxed sequences, the likeliest sequence under the model's held-out errors) is separate from the
objective (STL robustness of the whole predicted trajectory;
or the VFS baseline's reference MSE).

The seam: anything implementing :class:`Planner` (``plan(vfs, *, prefix=None, horizon=None) -> Plan``
and ``reset()``) can execute episodes (:func:`~torchrl_stl.execute.run_episodes`) and run in the
recipes; :func:`register_planner` makes a factory of one available by name (:func:`make_planner`, the
CLI's ``--planner``). :mod:`.factory` turns a config's planner fields into a planner (the setting a run
starts from, a name, a factory or a ready object).
"""

from .base import Plan, PlanningError, SkillSequencePlanner
from .cem import CategoricalCEMPlanner
from .chance import ChancePlanner
from .exhaustive import ExhaustivePlanner, all_sequences
from .factory import (
                      AUTO,
                      DEFAULT_SETTING,
                      PAPER_SETTING,
                      choose_planner,
                      make_planner,
                      planner_choices,
                      resolve_planner,
                      resolve_setting,
)
from .gradient import GradientPlanner
from .mppi import CategoricalMPPIPlanner
from .objectives import ReferenceMSEObjective, STLObjective, reference_trajectory
from .protocol import Planner, RetargetablePlanner, check_planner
from .random_shooting import RandomShootingPlanner
from .registry import PLANNERS, get_planner, planner_factory, planner_names, register_planner

__all__ = [
    "CategoricalCEMPlanner", "CategoricalMPPIPlanner", "ChancePlanner", "ExhaustivePlanner", "GradientPlanner",
    "all_sequences", "Plan", "Planner",
    "PlanningError", "PLANNERS", "RandomShootingPlanner", "ReferenceMSEObjective", "RetargetablePlanner",
    "STLObjective", "SkillSequencePlanner", "check_planner", "get_planner", "planner_factory", "planner_names",
    "reference_trajectory", "register_planner", "make_planner", "planner_choices", "resolve_planner",
    "resolve_setting", "choose_planner", "AUTO", "DEFAULT_SETTING", "PAPER_SETTING",
]
