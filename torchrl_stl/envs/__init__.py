"""Environments: ZoneEnv (pure torch), its gymnasium front-end, and (later) SkillEnv, VFS world model.

Importing this module registers ``gymnasium.make("torchrl_stl/Zones-v0")``; without importing it
first, ``gymnasium.make("torchrl_stl.envs:torchrl_stl/Zones-v0")`` does the import itself.
"""

from .skill_env import SkillEnv
from .world_model import VFSWorldModelEnv
from .zone_task import ZoneTaskEnv
from .zones import ZONE_COLORS, ZoneConstants, ZoneEnv, pseudo_lidar, yaw_rate
from .zones_gym import ZonesGymEnv, register_gymnasium

register_gymnasium()

__all__ = ["SkillEnv", "VFSWorldModelEnv", "ZONE_COLORS", "ZoneConstants", "ZoneEnv", "ZonesGymEnv", "ZoneTaskEnv",
           "pseudo_lidar", "yaw_rate"]
