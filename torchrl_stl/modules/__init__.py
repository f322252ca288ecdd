"""Policies, value functions, dynamics models and planners."""

from .scripted import ScriptedZoneController

__all__ = ["ScriptedZoneController"]
