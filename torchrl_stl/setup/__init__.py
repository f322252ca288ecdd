"""The setup layer, between the recipes and the library: a recipe's config and the objects given in
place of names and folders, resolved once into what its loop runs.

:mod:`.loading` loads the shipped (or given) skills and dynamics with user-facing errors and builds
the high-level env and the options the skills execute; :mod:`.resolution` turns a ``plan`` /
``evaluate`` config into a :class:`Setup` (every default filled in, with where it came from). The
recipes (:mod:`torchrl_stl.recipes`) call it; it imports only the library below it.
"""

from .loading import (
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
from .resolution import BETWEEN_SAMPLES, Setup, resolve_episode, resolve_formula, resolve_setup

__all__ = ["AVOID_MODES", "BETWEEN_SAMPLES", "Setup", "adopt_skill_env", "check_skill_env_options", "default_options",
           "execution_options", "library_kind", "load_assets", "load_dynamics", "load_library", "load_skills",
           "make_skill_env", "option_choices", "option_setup", "resolve", "resolve_defaults", "resolve_episode",
           "resolve_formula", "resolve_setup"]
