"""Policies, value functions, dynamics models and planners."""

from .scripted import ScriptedZoneController
from .skills import SkillCheckpointError, SkillLibrary

__all__ = ["ScriptedZoneController", "SkillCheckpointError", "SkillLibrary"]
