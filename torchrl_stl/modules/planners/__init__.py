"""Skill-sequence planners over a VFS model env (TorchRL ``MPCPlannerBase`` subclasses).

The search (random shooting, categorical CEM, discrete MPPI, exhaustive) is separate from the objective
(STL robustness of the whole predicted trajectory; or the VFS baseline's reference MSE).
"""

from .base import Plan, PlanningError, SkillSequencePlanner
from .cem import CategoricalCEMPlanner
from .exhaustive import ExhaustivePlanner, all_sequences
from .mppi import MPPIPlanner
from .objectives import ReferenceMSEObjective, STLObjective, reference_trajectory
from .random_shooting import RandomShootingPlanner

PLANNERS = {"rs": RandomShootingPlanner, "cem": CategoricalCEMPlanner, "mppi": MPPIPlanner,
            "exhaustive": ExhaustivePlanner}

__all__ = [
    "CategoricalCEMPlanner", "ExhaustivePlanner", "MPPIPlanner", "all_sequences", "Plan", "PlanningError", "PLANNERS", "RandomShootingPlanner",
    "ReferenceMSEObjective", "STLObjective", "SkillSequencePlanner", "reference_trajectory",
]
