"""Skill-sequence planners over a VFS model env (TorchRL ``MPCPlannerBase`` subclasses).

The search (random shooting, categorical CEM, discrete MPPI) is separate from the objective
(STL robustness of the whole predicted trajectory; or the VFS baseline's reference MSE).
"""

from .base import Plan, PlanningError, SkillSequencePlanner
from .cem import CategoricalCEMPlanner
from .mppi import MPPIPlanner
from .objectives import ReferenceMSEObjective, STLObjective, reference_trajectory
from .random_shooting import RandomShootingPlanner

PLANNERS = {"rs": RandomShootingPlanner, "cem": CategoricalCEMPlanner, "mppi": MPPIPlanner}

__all__ = [
    "CategoricalCEMPlanner", "MPPIPlanner", "Plan", "PlanningError", "PLANNERS", "RandomShootingPlanner",
    "ReferenceMSEObjective", "STLObjective", "SkillSequencePlanner", "reference_trajectory",
]
