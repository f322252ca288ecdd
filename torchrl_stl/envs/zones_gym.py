"""A single-env gymnasium interface over :class:`ZoneEnv` (same code, batch size [])."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from .zones import ZoneEnv

__all__ = ["ZonesGymEnv", "register_gymnasium", "GYM_ID"]

GYM_ID = "torchrl_stl/Zones-v0"


class ZonesGymEnv(gym.Env):
    """``gymnasium.make("torchrl_stl/Zones-v0", goal="red")``: the ZoneEnv for users outside TorchRL.

    Observation: a ``Box`` of the flat ZoneEnv observation, with the goal one-hot appended in
    goal-conditioned modes. ``info`` carries ``inside`` (per colour), ``robot_pos``,
    ``robot_heading``, ``zone_pos`` and the goal index. Keyword arguments go to :class:`ZoneEnv`
    (``max_steps`` is the env's own time limit, reported as ``truncated``).
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode: str | None = None, **kwargs):
        kwargs.pop("batch_size", None)
        self.env = ZoneEnv(batch_size=[], **kwargs)
        self.render_mode = render_mode
        extra = self.env.num_colors if self.env.goal_conditioned else 0
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.env.obs_dim + extra,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._td: TensorDict | None = None

    def _obs_info(self, td):
        obs = td["observation"]
        if self.env.goal_conditioned:
            obs = torch.cat([obs, td["goal"]], -1)
        info = {
            "inside": dict(zip(self.env.colors, td["inside"].tolist())),
            "robot_pos": td["robot_pos"].numpy().copy(),
            "robot_heading": float(td["robot_heading"]),
            "zone_pos": td["zone_pos"].numpy().copy(),
        }
        if self.env.goal_conditioned:
            info["goal"] = self.env.colors[int(td["goal"].argmax())]
        return obs.numpy().astype(np.float32), info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        fixed = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in (options or {}).items()
                 if k in ("robot_pos", "robot_heading", "zone_pos")}
        if options and "goal" in options:
            g = options["goal"]
            idx = self.env.colors.index(g) if isinstance(g, str) else int(g)
            fixed["goal"] = torch.nn.functional.one_hot(torch.tensor(idx), self.env.num_colors).float()
        td = TensorDict(fixed, batch_size=[]) if fixed else None
        self._td = self.env.reset(td, set_state=True) if fixed else self.env.reset()
        return self._obs_info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        self._td["action"] = torch.as_tensor(np.asarray(action, dtype=np.float32))
        nxt = self.env.step(self._td)["next"]
        self._td = nxt.exclude("reward", "done", "terminated", "truncated")
        obs, info = self._obs_info(nxt)
        return obs, float(nxt["reward"]), bool(nxt["terminated"]), bool(nxt["truncated"]), info

    def render(self):
        return self.env.render(self._td)


def register_gymnasium() -> None:
    if GYM_ID not in gym.registry:
        gym.register(GYM_ID, entry_point="torchrl_stl.envs.zones_gym:ZonesGymEnv")
