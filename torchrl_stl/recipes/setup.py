"""The recipes' config resolution, where it was: :mod:`torchrl_stl.setup.resolution` defines it (and
:mod:`torchrl_stl.modules.planners.factory` the planner setting)."""

from __future__ import annotations

from ..modules.planners.factory import DEFAULT_SETTING, PAPER_SETTING, resolve_planner, resolve_setting
from ..setup.resolution import BETWEEN_SAMPLES, Setup, resolve_episode, resolve_formula, resolve_setup

__all__ = ["Setup", "resolve_setup", "resolve_episode", "resolve_formula", "BETWEEN_SAMPLES", "resolve_setting",
           "resolve_planner", "DEFAULT_SETTING", "PAPER_SETTING"]
