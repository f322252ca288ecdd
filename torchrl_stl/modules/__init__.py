"""Policies, value functions, dynamics models and planners."""

from .dynamics import DynamicsCheckpointError, VFSDynamics, VFSDynamicsNet
from .errors_model import DynamicsErrors
from .options import OptionSet
from .skills import SkillCheckpointError, SkillLibrary
from .skills_contract import Skills, SkillsContractError, check_skills

__all__ = ["DynamicsCheckpointError", "DynamicsErrors", "OptionSet", "VFSDynamics", "VFSDynamicsNet",
           "SkillCheckpointError", "SkillLibrary", "Skills", "SkillsContractError",
           "check_skills"]
