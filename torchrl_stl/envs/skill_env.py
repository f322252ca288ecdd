"""SkillEnv: the option env under the paper's high-level environment. One step runs one option for tau low-level steps."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from ..modules.options import OptionSet
from ..modules.skills import observation_of
from ..modules.skills_contract import check_skills
from ._specs import done_spec

__all__ = ["SkillEnv"]

_DONE_KEYS = ("reward", "done", "terminated", "truncated")


class SkillEnv(EnvBase):
    """The option env: one high-level step runs one option of a skill library for ``tau`` low-level steps.

    The action is a one-hot over the ``options`` (by default the paper's actions, one per skill:
    "reach goal i"; with reach-avoid skills an :class:`~torchrl_stl.modules.options.OptionSet`
    of ``(goal, avoid set)`` pairs). The step runs the option's deterministic policy for ``tau``
    low-level steps (no reset when the goal is reached) and returns the final low-level
    observation. The low-level trajectory of the step is recorded under ``("low_level", key)``
    with shape ``[*B, tau, ...]``: ``"regions"`` (``[*B, tau, k]``: the env contract's region
    signal, positive where the region of each skill's goal holds: the ground truth of the
    metrics), ``"position"`` (``[*B, tau, 2]``, where the contract has one, for pictures) and every
    key of ``record``. On reset every entry holds the start.

    The VFS is not computed here: the pipeline's high-level env is
    ``TransformedEnv(SkillEnv(low, skills), VFSTransform(skills))``, which writes ``"vfs"`` on
    reset and step (:func:`torchrl_stl.recipes.make_skill_env` builds it).

    The low-level env is driven through its public ``reset`` / ``step`` only; what else is needed
    of it comes from its :class:`~torchrl_stl.envs.EnvContract`.

    Args:
        env: the low-level env, without a goal of its own and without a time limit (e.g.
            ``ZoneEnv([B], goal=None, max_steps=None)``, or ``contract.make(B, seed=0)``).
        skills: the skills (:class:`~torchrl_stl.modules.Skills`: ``names``, ``values(obs)``,
            ``act(obs, goal, avoid)``); their ``names`` must be regions of the contract.

    Keyword Args:
        contract: the env's :class:`~torchrl_stl.envs.EnvContract` (or a registered name / entry
            point). ``None``: the env's own ``contract`` attribute (ZoneEnv, ManiSkill), else the
            one the skills' ``meta["env_name"]`` names.
        tau: low-level steps per high-level step (the paper: 100).
        max_steps: high-level time limit (truncation); ``None`` for none.
        record: further low-level keys recorded at every low-level step.
        on_reach: ``"continue"`` (the paper: the skill's policy keeps running after its goal is
            reached) or ``"hold"`` (the option ends at its goal: while the goal's region holds, the
            contract's ``hold_action`` replaces the policy, so the robot stops there until the next
            high-level step; skills with a ``hold_action(obs)`` that returns an action hold with it
            instead, :meth:`hold_action`).
        options: the high-level actions (default ``OptionSet.reach(skills.names)``). Options with
            avoid sets need reach-avoid skills (``skills.avoid_conditioned``) or a ``shield``.
        shield: a value shield (GCRL-LTL's rule), for skills that do not avoid by themselves or as
            a last resort over reach-avoid skills: while the reach value of an avoided goal
            exceeds both ``shield`` and the goal's value, or an avoided region holds, the option
            retreats from it (for at least ``retreat_steps`` low-level steps) instead of acting:
            the contract's ``retreat_action`` where it has one (ZoneEnv: straight away from the
            nearest zone of the colour), else the negated action of that region's reach skill.
        detour: with avoid sets, let the policy act on the contract's ``detour_observation``
            where it has one (ManiSkill: the goal block points at a waypoint around the avoided
            discs in the way), instead of the observation itself. The VFS and the records are
            unchanged. ``False``: never.
        latch: with ``on_reach="hold"``, once an option sees its goal reached it holds there until
            the option ends, even where a later step no longer sees it (the hold does not release
            and hand a cube lying in the goal back to a policy that pushes it on). ``None``
            (default): the skills' ``hold_latch`` attribute where they have one (pixel skills, whose
            goal test is an estimate that flickers at the disc's edge), else ``False``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stl.envs import ZoneEnv
        >>> from torchrl_stl.modules import SkillLibrary
        >>> from torchrl_stl.transforms import VFSTransform
        >>> low = ZoneEnv([2], goal=None, max_steps=None, seed=0)
        >>> skills = SkillLibrary(low.colors, low.obs_dim)
        >>> env = TransformedEnv(SkillEnv(low, skills, tau=10), VFSTransform(skills))
        >>> td = env.rollout(3)
        >>> td["next", "vfs"].shape, td["next", "low_level", "regions"].shape
        (torch.Size([2, 3, 4]), torch.Size([2, 3, 10, 4]))
    """

    batch_locked = False
    _supports_set_state = True

    def __init__(
        self,
        env: EnvBase,
        skills,
        *,
        contract=None,
        tau: int = 100,
        max_steps: int | None = None,
        record: Sequence[str] = (),
        on_reach: str = "continue",
        options: OptionSet | None = None,
        shield: float | None = None,
        detour: bool = True,
        latch: bool | None = None,
    ):
        if getattr(env, "goal_conditioned", False):
            raise ValueError("SkillEnv needs a low-level env without a goal (e.g. ZoneEnv(goal=None)); "
                             "the skills supply the goals")
        check_skills(skills)
        contract = self.contract_for(env, skills, contract)
        if on_reach not in ("continue", "hold"):
            raise ValueError(f"on_reach must be 'continue' or 'hold', got {on_reach!r}")
        if on_reach == "hold" and contract.hold_action is None and getattr(skills, "hold_action", None) is None:
            raise ValueError(f"on_reach='hold' needs a hold action: env {contract.name!r}'s contract has no hold_action")
        if tau < 1:
            raise ValueError(f"tau must be >= 1, got {tau}")
        options = OptionSet.reach(skills.names) if options is None else options
        if tuple(options.names) != tuple(skills.names):
            raise ValueError(f"options over {options.names} for skills {tuple(skills.names)}")
        self._policy_avoids = bool(getattr(skills, "avoid_conditioned", False))
        if options.has_avoid and not self._policy_avoids and shield is None:
            raise ValueError("these options avoid colours: they need reach-avoid skills "
                             "(SkillLibrary(avoid_conditioned=True)) or a value shield (shield=...)")
        if shield is not None and not 0.0 <= shield <= 1.0:
            raise ValueError(f"shield must be a value threshold in [0, 1], got {shield}")
        super().__init__(device=env.device, batch_size=env.batch_size)
        self.env, self.skills, self.tau, self.max_steps = env, skills, int(tau), max_steps
        self.contract = contract
        self._region_index = contract.indices_of(skills.names).to(env.device)  # skill i -> region
        self.options, self.shield = options, shield
        # what the skills read: the env's "observation", or (pixel skills) a tensordict of their obs_keys
        self._obs_keys = tuple(getattr(skills, "obs_keys", None) or ())
        # a detour rewrites the features' goal block: only for skills that read the features
        self.detour = bool(detour) and contract.detour_observation is not None and not self._obs_keys
        self.record, self.on_reach = tuple(record), on_reach
        self.latch = bool(getattr(skills, "hold_latch", False)) if latch is None else bool(latch)
        if hasattr(skills, "check_env"):
            skills.check_env(env)
        self._low_state_keys = [k for k in env.state_spec.keys(True, True)]
        self._low_obs_keys = [k for k in env.observation_spec.keys(True, True)]
        self._make_specs()

    @staticmethod
    def contract_for(env, skills, contract=None):
        """The contract a SkillEnv over ``env`` and ``skills`` uses (see the ``contract`` argument)."""
        from .contract import EnvContractError, get_env
        from .registry import contract_of

        if contract is not None:
            return get_env(contract)
        own = getattr(env, "contract", None)
        if own is not None:
            return get_env(own)
        if getattr(skills, "meta", {}).get("env_name") is not None:
            return contract_of(skills)
        raise EnvContractError(f"SkillEnv over a {type(env).__name__} needs its EnvContract (contract=...)")

    @property
    def k(self) -> int:
        """Number of skills (the VFS size)."""
        return self.skills.k

    @property
    def num_options(self) -> int:
        """Number of high-level actions (the action one-hot's size)."""
        return self.options.n

    @property
    def has_position(self) -> bool:
        """Whether the contract gives a 2-D position (recorded as ``("low_level", "position")``)."""
        return self.contract.position is not None

    def regions(self, low: TensorDictBase) -> torch.Tensor:
        """``[*B, k]`` the contract's region signal of a low-level tensordict, in the skills' order
        (positive: the region of that skill's goal holds)."""
        return self.contract.signal(low, self._region_index)

    def _records(self, low: TensorDictBase, regions: torch.Tensor) -> dict:
        rec = {"regions": regions}
        if self.has_position:
            rec["position"] = self.contract.position(low)
        for key in self.record:
            rec[key] = low[key]
        return rec

    def _make_specs(self) -> None:
        B, dev = self.batch_size, self.device
        low_obs = self.env.observation_spec.clone()
        obs = Composite(shape=B, device=dev)
        for key in self._low_obs_keys:
            obs[key] = low_obs[key]
        obs["skill_step"] = Unbounded(shape=B, dtype=torch.int64, device=dev)
        rec = Composite(shape=(*B, self.tau), device=dev)
        rec["regions"] = Unbounded(shape=(*B, self.tau, self.k), dtype=torch.float32, device=dev)
        if self.has_position:
            rec["position"] = Unbounded(shape=(*B, self.tau, 2), dtype=torch.float32, device=dev)
        for key in self.record:
            src = low_obs[key]
            rec[key] = src.clone().unsqueeze(len(B)).expand(*B, self.tau, *src.shape[len(B):])
        obs["low_level"] = rec
        self.observation_spec = obs
        state = Composite(shape=B, device=dev)
        for key in self._low_state_keys:
            state[key] = self.env.state_spec[key].clone()
        state["skill_step"] = Unbounded(shape=B, dtype=torch.int64, device=dev)
        self.state_spec = state
        n = self.num_options
        self.action_spec = OneHot(n, shape=(*B, n), dtype=torch.int64, device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=dev)
        self.done_spec = done_spec(B, dev)

    def _set_seed(self, seed: int | None) -> None:
        self.env.set_seed(seed)

    def _resolve_set_state(self, set_state, tensordict, select_reset_only):
        return super()._resolve_set_state(bool(set_state), tensordict, select_reset_only)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        low_in, set_state = None, kwargs.pop("set_state", None)
        if tensordict is not None:
            keys = [k for k in (*self._low_state_keys, "_reset") if k in tensordict.keys(True, True)]
            low_in = tensordict.select(*keys)
            if set_state and not any(k != "_reset" for k in keys):
                set_state = False  # nothing to set: a fresh reset
        if self.env._supports_set_state:
            low = self.env.reset(low_in, set_state=bool(set_state), **kwargs)
        else:
            low = self.env.reset(low_in, **kwargs)
        out = low.select(*self._low_obs_keys, "done", "terminated", "truncated", strict=False)
        out.set("skill_step", torch.zeros(low.batch_size, dtype=torch.int64, device=self.device))
        rec = {key: v.unsqueeze(low.batch_dims).expand(*low.batch_size, self.tau, *v.shape[low.batch_dims:]).clone()
               for key, v in self._records(low, self.regions(low)).items()}
        out.set("low_level", TensorDict(rec, batch_size=[*low.batch_size, self.tau]))
        return out

    retreat_steps: int = 15
    """Low-level steps a shield's retreat lasts once triggered (it would otherwise end at the
    threshold's edge, and the policy take the robot straight back)."""

    def _low_action(self, low: TensorDictBase, goal: torch.Tensor, avoid: torch.Tensor, regions: torch.Tensor,
                    escape: dict | None = None, held: torch.Tensor | None = None) -> torch.Tensor:
        """The option's low-level action: its policy, the shield's retreat, or the hold at the goal.

        ``regions``: :meth:`regions` of ``low``. ``escape`` carries a triggered retreat across
        low-level steps (``{"steps": [*B] long, "colour": [*B, k]}``, updated in place; ``None``:
        this step alone). ``held`` (``[*B]`` bool, updated in place; the option's ``latch``): where
        the option has seen its goal reached at an earlier step, it holds whatever this step sees."""
        obs = self.skill_observation(low)
        # where the goal is reached, once per step (for pixel skills an encoder pass)
        at_goal = self.goal_reached(low, obs, goal, regions) if self.on_reach == "hold" else None
        if at_goal is not None and held is not None:
            at_goal = at_goal | held
            held.copy_(at_goal)
        braked = self._braked_everywhere(low, obs, goal, avoid, regions, at_goal)
        if braked is not None:
            if escape is not None:  # the shield's only effect there: a running retreat counts down
                escape["steps"] = (escape["steps"] - 1).clamp(min=0)
            return braked
        seen = self.contract.detour_observation(self.env, low, goal, avoid) if self.detour else obs
        action = self.skills.act(seen, goal, avoid if self._policy_avoids else None)
        # the shield and the brake are computed only where some env needs them (a plan's step at
        # batch 1 mostly needs neither): same actions, a third less work per low-level step
        if self.shield is not None and bool((avoid > 0.5).any()):
            v = self.skills.values(obs)
            threat = torch.where(avoid > 0.5, v, torch.full_like(v, -1.0))
            v_goal = (v * goal).sum(-1)
            unsafe = threat.amax(-1) > torch.clamp(v_goal, min=self.shield)
            # inside an avoided region the robot always gets out, whatever the values say (values
            # that dip under the threshold inside would otherwise hand the robot back to a policy
            # that pushes it in again)
            trapped = (regions > 0) & (avoid > 0.5)
            unsafe = unsafe | trapped.any(-1)
            worst = torch.nn.functional.one_hot((threat + 2.0 * trapped).argmax(-1), self.k).to(goal.dtype)
            if escape is not None:
                keep = (escape["steps"] > 0) & ~unsafe
                worst = torch.where(keep[..., None], escape["colour"], worst)
                escape["steps"] = torch.where(unsafe, torch.full_like(escape["steps"], self.retreat_steps),
                                              (escape["steps"] - 1).clamp(min=0))
                escape["colour"] = worst
                unsafe = unsafe | keep
            if bool(unsafe.any()):
                if self.contract.retreat_action is not None:
                    retreat = self.contract.retreat_action(self.env, low, self._to_regions(worst))
                else:
                    retreat = -self.skills.act(obs, worst)
                action = torch.where(unsafe[..., None], retreat, action)
        if at_goal is not None and bool(at_goal.any()):
            action = torch.where(at_goal[..., None], self.hold_action(low, obs), action)
        return action

    def _to_regions(self, mask: torch.Tensor) -> torch.Tensor:
        """A ``[*B, k]`` mask over the skills as a ``[*B, C]`` mask over the contract's regions."""
        out = torch.zeros((*mask.shape[:-1], len(self.contract.regions)), dtype=mask.dtype, device=mask.device)
        return out.index_copy(-1, self._region_index, mask)

    def hold_action(self, low: TensorDictBase, obs) -> torch.Tensor:
        """The action that holds at a reached goal: the skills' own ``hold_action(obs)`` where they
        have one that returns an action (pixel skills that back the gripper off the cube), else the
        contract's ``hold_action``."""
        own = getattr(self.skills, "hold_action", None)
        action = own(obs) if own is not None else None
        return self.contract.hold_action(self.env, low) if action is None else action

    def goal_reached(self, low: TensorDictBase, obs, goal: torch.Tensor, regions: torch.Tensor | None = None
                     ) -> torch.Tensor:
        """``[*B]`` bool: the option's goal is reached, as the hold (``on_reach="hold"``) sees it.
        Skills that read only sensors (pixel skills, with a ``sees_goal(obs, goal)``) decide from
        what they see, so that no privileged state steers the robot; the others from the contract's
        region signal (``regions``: :meth:`regions` of ``low``, computed if not given)."""
        sees = getattr(self.skills, "sees_goal", None)
        if sees is not None:
            return sees(obs, goal)
        regions = self.regions(low) if regions is None else regions
        return ((regions > 0) & (goal > 0.5)).any(-1)

    def skill_observation(self, low: TensorDictBase):
        """What the skills read of the low-level tensordict: ``"observation"``, or for skills with
        ``obs_keys`` (pixel skills) the sub-tensordict of those keys."""
        return observation_of(self.skills, low)

    def _braked_everywhere(self, low: TensorDictBase, obs, goal: torch.Tensor, avoid: torch.Tensor,
                           regions: torch.Tensor, at_goal: torch.Tensor | None = None) -> torch.Tensor | None:
        """The hold action when every env of the batch holds at its goal and the shield cannot fire
        there, else ``None``: then the policy's action would be replaced anyway, so it is not computed
        (a plan's batch-1 episode spends most of its low-level steps holding at a goal).

        The shield cannot fire where the skills' own ``at_goal`` holds (the goal's value is then
        exactly 1, and no clamped value exceeds it) and no avoided region holds; a running retreat
        only counts down (``keep`` is then true and ``unsafe`` false). ``at_goal``:
        :meth:`goal_reached`, where the caller has it already."""
        if self.on_reach != "hold":
            return None
        if at_goal is None:
            at_goal = self.goal_reached(low, obs, goal, regions)
        if not bool(at_goal.all()):
            return None
        if self.shield is not None and bool((avoid > 0.5).any()):
            trapped = ((regions > 0) & (avoid > 0.5)).any(-1)
            skills_at_goal = getattr(self.skills, "at_goal", None)
            if skills_at_goal is None or not bool((skills_at_goal(obs, goal) & ~trapped).all()):
                return None
        return self.hold_action(low, obs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        option = tensordict["action"].argmax(-1)
        goal, avoid = self.options.goal_onehot(option), self.options.avoid_mask(option)
        low = tensordict.select(*self._low_state_keys, *[k for k in self._low_obs_keys if k not in self._low_state_keys],
                                strict=False)
        regions = self.regions(low)
        trail = []
        escape = {"steps": torch.zeros(goal.shape[:-1], dtype=torch.long, device=goal.device),
                  "colour": torch.zeros_like(goal)}
        held = torch.zeros(goal.shape[:-1], dtype=torch.bool, device=goal.device) if self.latch else None
        with torch.no_grad():
            for _ in range(self.tau):
                low["action"] = self._low_action(low, goal, avoid, regions, escape, held)
                low = self.env.step(low).get("next")
                regions = self.regions(low)
                trail.append(self._records(low, regions))
        out = low.select(*self._low_obs_keys)
        bdims = low.batch_dims
        out.set("low_level", TensorDict({key: torch.stack([r[key] for r in trail], bdims) for key in trail[0]},
                                        batch_size=[*low.batch_size, self.tau]))
        steps = tensordict["skill_step"] + 1
        out.set("skill_step", steps)
        shape = (*low.batch_size, 1)
        truncated = (steps >= self.max_steps)[..., None] if self.max_steps else torch.zeros(shape, dtype=torch.bool,
                                                                                              device=self.device)
        out.set("reward", torch.zeros(shape, device=self.device))
        out.set("terminated", torch.zeros(shape, dtype=torch.bool, device=self.device))
        out.set("truncated", truncated)
        out.set("done", truncated.clone())
        return out
