"""Policies, value functions, dynamics models and planners."""

from .dynamics import DynamicsCheckpointError, VFSDynamics, VFSDynamicsNet
from .options import OptionSet
from .scripted import ScriptedZoneController
from .skills import SkillCheckpointError, SkillLibrary

__all__ = ["DynamicsCheckpointError", "OptionSet", "VFSDynamics", "VFSDynamicsNet", "ScriptedZoneController",
           "SkillCheckpointError", "SkillLibrary"]
