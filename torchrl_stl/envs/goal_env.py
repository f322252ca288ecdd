"""RegionGoalEnv: the goal-conditioned env of skill training, built from any env contract.

Skills are trained on episodes with one goal region each: reward 1 and termination when the goal's
region holds (the contract's region signal, the env's own ground truth), a failure (reward 0,
terminated) when an avoided region holds first, truncation at a time limit. This wrapper turns
any env that meets the :class:`~torchrl_stl.envs.EnvContract` into such an env, so that the
library's PPO recipe (``train-skills``) trains skills for it with no goal mode of its own.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from ._specs import done_spec

__all__ = ["RegionGoalEnv", "make_region_goal_env"]


class RegionGoalEnv(EnvBase):
    """A goal-conditioned view of a batched env (batch ``[N]``): a goal region per episode.

    Keys added to the base env's: ``"goal"`` (``[N, C]`` one-hot float over ``names``),
    ``"avoid"`` (``[N, C]`` multi-hot float, with ``avoid_prob > 0``), ``"step_count"``
    (``[N, 1]`` low-level steps of the episode); ``"reward"``, ``"done"``, ``"terminated"`` and
    ``"truncated"`` are this wrapper's. At every reset the goal is drawn among the regions that do
    not hold at the new start (where every region holds, among all), and each other region is
    avoided with probability ``avoid_prob``. A reset with ``set_state=True`` keeps a ``"goal"`` /
    ``"avoid"`` given in the tensordict. Partial resets (a ``"_reset"`` mask, what a TorchRL
    collector sends for the episodes that ended) reset only those episodes of the base env, which
    must support them.

    Args:
        env: the base env (batch ``[N]``; no time limit of its own is needed).
        contract: its :class:`~torchrl_stl.envs.EnvContract` (``get_env(name)`` for a registered one).

    Keyword Args:
        goal: ``"random"`` (per episode) or a region name (every episode).
        names: the goal regions, in the one-hot's order (default: every region of the contract).
        avoid_prob: probability that a non-goal region is avoided in an episode (0: no avoid sets,
            and no ``"avoid"`` key).
        max_steps: time limit of an episode (``None``: none).
        seed: seed of the goal and avoid draws (the base env keeps its own).
        shaping: ``c > 0`` adds potential-based shaping ``c * (gamma * phi(s') - phi(s))`` to the
            reward, with ``phi`` the goal region's signal (for a signed margin such as a distance to
            the region, this rewards progress towards it; it leaves the optimal policies unchanged,
            Ng et al. 1999). Meant for a floating region signal; 0 (default): none.
        gamma: the discount of the shaping (the learner's).

    Examples:
        >>> from torchrl_stl.envs import get_env
        >>> zones = get_env("zones")
        >>> env = RegionGoalEnv(zones.make(4, seed=0), zones, max_steps=10, seed=0)
        >>> td = env.rollout(3)
        >>> td["goal"].shape, td["next", "reward"].shape
        (torch.Size([4, 3, 4]), torch.Size([4, 3, 1]))
    """

    _supports_set_state = True

    def __init__(self, env: EnvBase, contract, *, goal: str = "random",
                 names: Sequence[str] | None = None, avoid_prob: float = 0.0, max_steps: int | None = 500,
                 seed: int = 0, shaping: float = 0.0, gamma: float = 0.99):
        names = tuple(contract.regions if names is None else names)
        if goal != "random" and goal not in names:
            raise ValueError(f"goal must be 'random' or one of {names}, got {goal!r}")
        if not 0.0 <= avoid_prob <= 1.0:
            raise ValueError(f"avoid_prob must be in [0, 1], got {avoid_prob}")
        if shaping < 0 or not 0 < gamma <= 1:
            raise ValueError(f"shaping must be >= 0 and gamma in (0, 1], got {shaping} and {gamma}")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {max_steps}")
        if len(env.batch_size) != 1:
            raise ValueError(f"RegionGoalEnv needs a base env of one batch dimension, got {tuple(env.batch_size)}")
        super().__init__(device=env.device, batch_size=env.batch_size)
        self.env, self.contract, self.names = env, contract, names
        self.goal, self.avoid_prob, self.max_steps = goal, float(avoid_prob), max_steps
        self.shaping, self.gamma = float(shaping), float(gamma)
        self._index = contract.indices_of(names).to(env.device)
        self.rng = torch.Generator().manual_seed(int(seed))
        self._base_state = list(env.state_spec.keys(True, True))
        self._base_obs = list(env.observation_spec.keys(True, True))
        self._make_specs()

    goal_conditioned = True  # SkillEnv refuses it: the skills supply the goals there

    @property
    def k(self) -> int:
        """Number of goal regions."""
        return len(self.names)

    @property
    def avoids(self) -> bool:
        """Whether episodes have avoid sets (``avoid_prob > 0``)."""
        return self.avoid_prob > 0

    def _make_specs(self) -> None:
        B, dev, C = self.batch_size, self.device, self.k
        obs = Composite(shape=B, device=dev)
        for key in self._base_obs:
            obs[key] = self.env.observation_spec[key].clone()
        obs["goal"] = OneHot(C, shape=(*B, C), dtype=torch.float32, device=dev)
        if self.avoids:
            obs["avoid"] = Binary(C, shape=(*B, C), dtype=torch.float32, device=dev)
        obs["step_count"] = Unbounded(shape=(*B, 1), dtype=torch.int64, device=dev)
        self.observation_spec = obs
        state = Composite(shape=B, device=dev)
        for key in self._base_state:
            state[key] = self.env.state_spec[key].clone()
        state["goal"] = obs["goal"].clone()
        if self.avoids:
            state["avoid"] = obs["avoid"].clone()
        state["step_count"] = obs["step_count"].clone()
        self.state_spec = state
        self.action_spec = self.env.action_spec.clone()
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=dev)
        self.done_spec = done_spec(B, dev)

    @property
    def action_spec_unbatched(self):
        return self.env.action_spec_unbatched

    def _set_seed(self, seed: int | None) -> None:
        self.env.set_seed(seed)
        if seed is not None:
            self.rng.manual_seed(int(seed))

    def _holds(self, td: TensorDictBase) -> torch.Tensor:
        return self.contract.signal(td, self._index) > 0  # [N, C] bool

    def _draw(self, holds: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A goal one-hot (among the regions not holding) and an avoid multi-hot per row of ``holds``."""
        n, C = holds.shape
        if self.goal != "random":
            idx = torch.full((n,), self.names.index(self.goal), dtype=torch.long)
        else:
            free = (~holds.cpu()).float()
            free = torch.where(free.sum(-1, keepdim=True) > 0, free, torch.ones_like(free))
            idx = torch.multinomial(free, 1, generator=self.rng).squeeze(-1)
        goal = torch.nn.functional.one_hot(idx, C).float()
        avoid = (torch.rand(n, C, generator=self.rng) < self.avoid_prob).float() * (1 - goal)
        return goal.to(self.device), avoid.to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        set_state = bool(kwargs.pop("set_state", False))
        mask = None
        base_in = None
        if tensordict is not None:
            keys = [k for k in (*self._base_state, *self._base_obs, "_reset") if k in tensordict.keys(True, True)]
            base_in = tensordict.select(*keys)
            if "_reset" in tensordict.keys():
                mask = tensordict.get("_reset").reshape(self.batch_size[0], -1).any(-1)
        if self.env._supports_set_state:
            base = self.env.reset(base_in, set_state=set_state and base_in is not None
                                  and any(k != "_reset" for k in base_in.keys()))
        else:
            base = self.env.reset(base_in)
        goal, avoid = self._draw(self._holds(base))
        if set_state and tensordict is not None:
            if "goal" in tensordict.keys():
                goal = tensordict.get("goal").to(torch.float32)
            if "avoid" in tensordict.keys():
                avoid = tensordict.get("avoid").to(torch.float32)
        steps = torch.zeros((*self.batch_size, 1), dtype=torch.int64, device=self.device)
        if mask is not None and tensordict is not None and "goal" in tensordict.keys():
            keep = ~mask[:, None]
            goal = torch.where(keep, tensordict.get("goal"), goal)
            if self.avoids and "avoid" in tensordict.keys():
                avoid = torch.where(keep, tensordict.get("avoid"), avoid)
            if "step_count" in tensordict.keys():
                steps = torch.where(keep, tensordict.get("step_count"), steps)
        out = base.select(*self._base_obs, strict=False)
        out.set("goal", goal)
        if self.avoids:
            out.set("avoid", avoid)
        out.set("step_count", steps)
        flags = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update({"done": flags, "terminated": flags.clone(), "truncated": flags.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = [k for k in (*self._base_state, *self._base_obs) if k in tensordict.keys(True, True)]
        nxt = self.env.step(tensordict.select(*keys, "action")).get("next")
        goal = tensordict.get("goal")
        signal = self.contract.signal(nxt, self._index)
        holds = signal > 0
        reached = (holds & (goal > 0.5)).any(-1, keepdim=True)
        failed = torch.zeros_like(reached)
        if self.avoids:
            failed = (holds & (tensordict.get("avoid") > 0.5)).any(-1, keepdim=True) & ~reached
        steps = tensordict.get("step_count") + 1
        truncated = (steps >= self.max_steps) if self.max_steps else torch.zeros_like(reached)
        terminated = reached | failed
        out = nxt.select(*self._base_obs, strict=False)
        out.set("goal", goal)
        if self.avoids:
            out.set("avoid", tensordict.get("avoid"))
        out.set("step_count", steps)
        reward = reached.float()
        if self.shaping:
            before = (self.contract.signal(tensordict, self._index) * goal).sum(-1, keepdim=True)
            after = (signal * goal).sum(-1, keepdim=True)
            reward = reward + self.shaping * (torch.where(terminated, 0.0, self.gamma * after) - before)
        out.update({"reward": reward, "terminated": terminated, "truncated": truncated & ~terminated,
                    "done": terminated | truncated})
        return out


def make_region_goal_env(contract, batch: int, *, goal="random", max_steps: int | None = 500,
                         seed: int = 0, device="cpu", avoid: str | None = None, avoid_prob: float = 0.5,
                         shaping: float = 0.0, gamma: float = 0.99, **env_kwargs) -> RegionGoalEnv:
    """:class:`RegionGoalEnv` over ``contract.make(batch, ...)`` (what :meth:`EnvContract.make_goal`
    builds for a contract without a goal mode of its own). ``avoid="random"`` turns avoid sets on
    (with ``avoid_prob``), as the built-in envs' goal modes do."""
    base = contract.make(batch, seed=seed, device=device, **env_kwargs)
    return RegionGoalEnv(base, contract, goal=goal, max_steps=max_steps, seed=seed,
                         avoid_prob=avoid_prob if avoid == "random" else 0.0, shaping=shaping, gamma=gamma)

