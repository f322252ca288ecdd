"""ManiSkill3 push-to-zones: the paper's manipulation experiment (optional: ``torchrl-stl[maniskill]``).

``PushCubeToZones-v1``: a Panda arm pushes a cube on a table; four coloured, collision-free discs
(red, green, yellow, blue) lie on the table at random, separated places. ``evaluate()`` reports
``in_zone`` (bool ``[num_envs, 4]``: the cube's centre within a disc) and the disc positions.

:class:`ManiSkillZonesEnv` is a native TorchRL env over it, with the keys of
:class:`~torchrl_stl.envs.ZoneEnv` (``observation``, ``goal``, ``inside``, positions). Nothing here is
imported by ``import torchrl_stl``; building the env needs ManiSkill and a Vulkan driver
(see docs/maniskill-notes.md and the Makefile's ``vulkan`` step).

The package: :mod:`.task` (the ManiSkill task, its cameras and registration), :mod:`.layout` (the
observation's layout, the workspace, the camera projection, the detour) and :mod:`.wrapper`
(:class:`ManiSkillZonesEnv`).
"""

from __future__ import annotations

from .layout import (  # noqa: F401 (the layout's constants, for the modules that read the features)
    CUBE_XY,
    CUBE_Z,
    FEATURES,
    ON_TABLE_Z,
    SCENE_DIM,
    SHARED_DIM,
    WORKSPACE,
    ZONE_BLOCK,
    detour_features,
    detour_on,
    features_of,
    policy_camera_pixels,
    scene_noise,
    scene_of,
    with_scene_error,
)
from .task import (  # noqa: F401
    _RGBA,
    CAMERAS,
    CORNER_CAMERA,
    CUBE_RGBA,
    ENV_ID,
    ENV_ID_TWO_CAMERAS,
    POLICY_CAMERA,
    POLICY_FOV,
    TCP_START_XY,
    ZONE_COLORS,
    ZONE_RADIUS,
    make_maniskill_env,
    register,
)
from .wrapper import ManiSkillZonesEnv

__all__ = ["ZONE_COLORS", "ZONE_RADIUS", "ENV_ID", "FEATURES", "WORKSPACE", "POLICY_CAMERA", "register",
           "make_maniskill_env", "detour_features", "detour_on", "features_of", "scene_of", "SCENE_DIM",
           "POLICY_FOV", "CORNER_CAMERA", "CAMERAS", "ENV_ID_TWO_CAMERAS", "policy_camera_pixels", "scene_noise",
           "with_scene_error",
           "ManiSkillZonesEnv"]
