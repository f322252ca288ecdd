"""The recipes' asset loaders, where they were: :mod:`torchrl_stl.setup.loading` defines them."""

from __future__ import annotations

from ..assets import default_dynamics_path, default_skills_path  # noqa: F401
from ..setup.loading import (  # noqa: F401
    AVOID_MODES,
    adopt_skill_env,
    check_skill_env_options,
    default_options,
    execution_options,
    library_kind,
    load_assets,
    load_dynamics,
    load_library,
    load_skills,
    make_skill_env,
    option_choices,
    option_setup,
    resolve,
    resolve_defaults,
)

__all__ = ["load_skills", "load_dynamics", "load_assets", "make_skill_env", "resolve", "resolve_defaults",
           "default_options", "option_setup", "option_choices", "adopt_skill_env", "check_skill_env_options",
           "AVOID_MODES"]
