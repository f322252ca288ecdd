"""Recipes: short functions wiring the library's factories, shared by the CLI and the tests.

Every recipe takes a typed config and, where it runs an env, objects in place of names and folders:
``env=`` an :class:`~torchrl_stl.envs.EnvContract` (in the config's ``env`` field), ``skills=`` any
:class:`~torchrl_stl.modules.Skills`, ``dynamics=`` a :class:`~torchrl_stl.modules.VFSDynamics`.
The names below are imported when first used (each recipe module imports what it runs).
"""

from __future__ import annotations

import importlib

# public name -> the recipe module that defines it (no module is named like a function it exports,
# so ``torchrl_stl.recipes.collect`` is always the function)
_EXPORTS = {
    "CollectConfig": "collection", "collect": "collection", "load_dataset": "collection",
    "DynamicsTrainConfig": "dynamics_training", "train_dynamics": "dynamics_training",
    "evaluate_dynamics_on_fresh_episodes": "dynamics_training",
    "EvaluateConfig": "evaluation", "PlanningOptions": "evaluation", "evaluate": "evaluation",
    "make_planner": "evaluation", "load_trajectories": "evaluation", "trajectories_task_success": "evaluation",
    "PlanConfig": "plan", "plan_and_run": "plan",
    "SkillTrainConfig": "skill_training", "train_skills": "skill_training",
    "evaluate_skills": "skill_evaluation",
    "DemoConfig": "demo", "run_demo": "demo",
    "Setup": "setup", "resolve_setup": "setup", "resolve_episode": "setup", "resolve_formula": "setup",
    "BETWEEN_SAMPLES": "setup", "case_formula": "demo",
    "load_skills": "loading", "load_dynamics": "loading", "make_skill_env": "loading", "option_setup": "loading",
    "option_choices": "loading", "AVOID_MODES": "loading",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
