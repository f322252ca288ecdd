"""Recipes: short functions wiring the library's factories, shared by the CLI and the tests.

Every recipe takes a typed config and, where it runs an env, objects in place of names and folders:
``env=`` an :class:`~torchrl_stl.envs.EnvContract` (in the config's ``env`` field), ``skills=`` any
:class:`~torchrl_stl.modules.Skills`, ``dynamics=`` a :class:`~torchrl_stl.modules.VFSDynamics`.
The names below are imported when first used (each recipe module imports what it runs).
"""

from __future__ import annotations

import importlib

# public name -> the recipe module that defines it (``..x``: torchrl_stl.x) (no module is named like a function it exports,
# so ``torchrl_stl.recipes.collect`` is always the function)
_EXPORTS = {
    "CollectConfig": "configs", "collect": "collection", "load_dataset": "collection",
    "DynamicsTrainConfig": "configs", "train_dynamics": "dynamics_training",
    "evaluate_dynamics_on_fresh_episodes": "dynamics_training",
    "EvaluateConfig": "configs", "PlanningOptions": "configs", "evaluate": "evaluation",
    "make_planner": "evaluation", "load_trajectories": "evaluation", "trajectories_task_success": "evaluation",
    "PlanConfig": "configs", "plan_and_run": "plan",
    "SkillTrainConfig": "configs", "train_skills": "skill_training",
    "evaluate_skills": "skill_evaluation",
    "DemoConfig": "configs", "run_demo": "demo",
    "case_formula": "demo", "CASE_STUDIES": "demo",
    # the setup layer below the recipes (torchrl_stl.setup), exported here too
    "Setup": "..setup", "resolve_setup": "..setup", "resolve_episode": "..setup", "resolve_formula": "..setup",
    "BETWEEN_SAMPLES": "..setup", "load_skills": "..setup", "load_dynamics": "..setup", "make_skill_env": "..setup",
    "option_setup": "..setup", "option_choices": "..setup", "AVOID_MODES": "..setup",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        module = _EXPORTS[name]
        value = getattr(importlib.import_module(module if module.startswith(".") else f".{module}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
