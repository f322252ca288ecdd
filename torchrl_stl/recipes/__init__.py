"""Recipes: short functions wiring the library's factories, shared by the CLI and the tests.

Every recipe takes a typed config and, where it runs an env, objects in place of names and folders:
``env=`` an :class:`~torchrl_stl.envs.EnvContract` (in the config's ``env`` field), ``skills=`` any
:class:`~torchrl_stl.modules.Skills`, ``dynamics=`` a :class:`~torchrl_stl.modules.VFSDynamics`.
The names below are imported when first used (each recipe module imports what it runs).
"""

from __future__ import annotations

import importlib

# public name -> the recipe module that defines it
_EXPORTS = {
    "CollectConfig": "collect", "collect": "collect", "load_dataset": "collect",
    "DynamicsTrainConfig": "train_dynamics", "train_dynamics": "train_dynamics",
    "evaluate_dynamics_on_fresh_episodes": "train_dynamics",
    "EvaluateConfig": "evaluate", "PlanningOptions": "evaluate", "evaluate": "evaluate", "make_planner": "evaluate",
    "load_trajectories": "evaluate", "trajectories_task_success": "evaluate",
    "PlanConfig": "plan", "plan_and_run": "plan",
    "SkillTrainConfig": "train_skills", "train_skills": "train_skills",
    "evaluate_skills": "evaluate_skills",
    "DemoConfig": "demo", "run_demo": "demo",
    "load_skills": "loading", "load_dynamics": "loading", "make_skill_env": "loading", "option_setup": "loading",
    "option_choices": "loading", "AVOID_MODES": "loading",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        module = importlib.import_module(f"{__name__}.{_EXPORTS[name]}")
        # every name of that module at once: importing it set the package attribute of the module's
        # own name (``collect``, ``evaluate``, ...) to the module, which the function of that name replaces
        for other, where in _EXPORTS.items():
            if where == _EXPORTS[name]:
                globals()[other] = getattr(module, other)
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
