"""A scripted goal-reaching controller for ZoneEnv: steer toward the goal colour's lidar peak."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["ScriptedZoneController"]


class ScriptedZoneController(TensorDictModuleBase):
    """Turns toward the strongest lidar bin of the goal colour and drives when roughly aligned.

    The bearing is refined inside the bin from the lidar's alias spread (bin ``b`` holds the
    sensor value ``s``, bin ``b+1`` holds ``alpha s``, bin ``b-1`` holds ``(1 - alpha) s``).

    Args:
        num_colors, num_bins, agent_dim: observation layout of the ZoneEnv (defaults: 4, 10, 5).

    Keyword Args:
        color: a fixed goal colour index; ``None`` reads the one-hot ``goal_key``.
        turn_gain: yaw command per radian of bearing error.
        drive_cone: drive (a0 = 1) when the bearing error is below this (radians), else coast.
        observation_key, goal_key, action_key: tensordict keys.

    Examples:
        >>> from torchrl_stl.envs import ZoneEnv
        >>> env = ZoneEnv([16], goal="red", max_steps=500, seed=0)
        >>> td = env.rollout(500, ScriptedZoneController(), break_when_any_done=False)
        >>> bool(td["next", "terminated"].any())
        True
    """

    def __init__(
        self,
        num_colors: int = 4,
        num_bins: int = 10,
        agent_dim: int = 5,
        *,
        color: int | None = None,
        turn_gain: float = 3.0,
        drive_cone: float = math.pi / 4,
        observation_key: NestedKey = "observation",
        goal_key: NestedKey = "goal",
        action_key: NestedKey = "action",
    ):
        super().__init__()
        self.num_colors, self.num_bins, self.agent_dim = num_colors, num_bins, agent_dim
        self.color, self.turn_gain, self.drive_cone = color, turn_gain, drive_cone
        self.observation_key, self.goal_key, self.action_key = observation_key, goal_key, action_key
        self.in_keys = [observation_key] + ([] if color is not None else [goal_key])
        self.out_keys = [action_key]

    def bearing(self, obs: torch.Tensor, goal: torch.Tensor | None) -> torch.Tensor:
        """Estimated bearing (rad, in (-pi, pi]) of the nearest goal-colour zone, ``[*B]``."""
        lidar = obs[..., self.agent_dim:].unflatten(-1, (self.num_colors, self.num_bins))
        if self.color is not None:
            lid = lidar[..., self.color, :]
        else:
            lid = (lidar * goal[..., None]).sum(-2)
        n = self.num_bins
        v, b = lid.max(-1)
        vp = lid.gather(-1, ((b + 1) % n)[..., None]).squeeze(-1)
        vm = lid.gather(-1, ((b - 1) % n)[..., None]).squeeze(-1)
        alias = ((vp + (v - vm)) / (2 * v.clamp_min(1e-8))).clamp(0, 1)
        angle = (b.to(obs.dtype) + alias) * (2 * math.pi / n)
        return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        goal = None if self.color is not None else tensordict.get(self.goal_key)
        err = self.bearing(obs, goal)
        turn = (self.turn_gain * err).clamp(-1.0, 1.0)
        drive = (err.abs() < self.drive_cone).to(obs.dtype)
        tensordict.set(self.action_key, torch.stack([drive, turn], -1))
        return tensordict
