"""The PPO-trained skills as the planner's skills: a trained ``SkillLibrary`` read as a value function space.

``train_skills`` trains one goal-conditioned actor / critic (a :class:`torchrl_stl.modules.SkillLibrary`)
on :mod:`maze` through the library's generic goal env (``RegionGoalEnv``: reward 1 and termination when
the goal's box holds, an episode failed when an avoided box holds first). Its critic is what PPO needs,
not yet a VFS: it never sees a state inside its goal (reaching is terminal), and with potential-based
shaping by the goal's region margin ``phi`` it learns the shaped value, ``V_sparse - c * phi``.

:class:`MazeSkills` composes the VFS the planner reads from it, with the maze's own geometry (which the
user of an env knows): ``V_i = 1`` inside region ``i``; outside, ``outside * clamp(critic + c * phi_i,
0, 1)`` (the sparse value ``~ gamma ** steps to reach``, shrunk so that it stays under ``outside``). So
``V_i > 0.9`` holds exactly while the ball is in region ``i``, and the reach and avoid thresholds of
the formulas can both be 0.9. It meets the skills contract (``torchrl_stl.modules.Skills``): ``names``,
``k``, ``meta``, ``values``, ``act``, ``to``; the actions are the library's, unchanged.
"""

from __future__ import annotations

import torch

from torchrl_stl.modules import SkillLibrary

import maze

__all__ = ["MazeSkills"]


class MazeSkills(torch.nn.Module):
    """A trained :class:`~torchrl_stl.modules.SkillLibrary` with a VFS that reads "V_i > 0.9 <=> in region i".

    Args:
        lib: the library ``train_skills`` wrote (its ``meta["env"]`` must have ``scaled`` and
            ``observe_margins``: the observation is ``[x / 3, y / 3, vx / 5, vy / 5, margins / 5]``).
        shaping: the ``shaping`` coefficient it was trained with (default: its manifest's).
        outside: the largest value outside a region (< the thresholds, 0.9).
        env: keyword arguments of the env the skills run in when planning (default: the training
            env's, with corridor starts: no formula decided at its first step).
        defaults: execution settings (``meta["defaults"]``): they override the env contract's.
    """

    def __init__(self, lib: SkillLibrary, *, shaping: float | None = None, outside: float = 0.8,
                 env: dict | None = None, defaults: dict | None = None):
        super().__init__()
        trained = dict(lib.meta.get("env", {}))
        if not (trained.get("scaled") and trained.get("observe_margins")):
            raise ValueError(f"MazeSkills reads a scaled observation with the margins; these skills were trained on "
                             f"env {trained}")
        if shaping is None:
            shaping = getattr(lib, "manifest", {}).get("training_config", {}).get("shaping", 0.0)
        self.lib, self.shaping, self.outside = lib, float(shaping), float(outside)
        self.names = tuple(lib.names)
        self.avoid_conditioned = lib.avoid_conditioned
        self.meta = {**lib.meta, "env": {**trained, "starts": "corridors", **(env or {})},
                     "defaults": {**lib.meta.get("defaults", {}), **(defaults or {})}}
        self.register_buffer("index", torch.tensor([maze.NAMES.index(n) for n in self.names]))

    @property
    def k(self) -> int:
        return len(self.names)

    def inside(self, obs: torch.Tensor) -> torch.Tensor:
        """``[*B, k]`` bool: which skills' regions hold (from the observation's x, y)."""
        return maze.in_regions(obs[..., :2] * maze.POS_SCALE)[..., self.index]

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        margin = obs[..., 4:4 + len(maze.NAMES)][..., self.index] * maze.MARGIN_SCALE  # phi: < 0 outside
        sparse = (self.lib.values(obs, clamp=False) + self.shaping * margin).clamp(0.0, 1.0)
        return torch.where(self.inside(obs), torch.ones_like(sparse), self.outside * sparse)

    def act(self, obs: torch.Tensor, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> torch.Tensor:
        return self.lib.act(obs, goal, avoid)

    def check_env(self, env) -> None:
        self.lib.check_env(env)
