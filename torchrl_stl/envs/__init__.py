"""Environments: the env contract and its registry, ZoneEnv (pure torch), its gymnasium front-end,
SkillEnv (the option env over any env that meets the contract) and the VFS world model.

Importing this module registers ``gymnasium.make("torchrl_stl/Zones-v0")``; without importing it
first, ``gymnasium.make("torchrl_stl.envs:torchrl_stl/Zones-v0")`` does the import itself.
"""

from .contract import (
                       DEFAULT_SETTINGS,
                       EnvContract,
                       EnvContractError,
                       env_names,
                       env_reference,
                       get_env,
                       is_registered,
                       register_env,
                       unregister_env,
)
from .goal_env import RegionGoalEnv, make_region_goal_env
from .registry import contract_of, maniskill_contract, zones_contract
from .skill_env import SkillEnv
from .world_model import VFSWorldModelEnv
from .zone_task import ZoneTaskEnv
from .zones import ZONE_COLORS, ZoneConstants, ZoneEnv, pseudo_lidar, yaw_rate
from .zones_gym import ZonesGymEnv, register_gymnasium
from .zones_scripted import ScriptedZoneController

register_gymnasium()

__all__ = ["DEFAULT_SETTINGS", "EnvContract", "EnvContractError", "env_names", "env_reference", "get_env",
           "is_registered", "register_env", "unregister_env", "contract_of", "RegionGoalEnv",
           "make_region_goal_env", "maniskill_contract", "zones_contract",
           "SkillEnv", "VFSWorldModelEnv", "ZONE_COLORS", "ZoneConstants", "ZoneEnv", "ZonesGymEnv", "ZoneTaskEnv",
           "ScriptedZoneController", "pseudo_lidar", "yaw_rate"]
