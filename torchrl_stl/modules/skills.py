"""Goal-reaching skills and their value functions: the SkillLibrary.

A library of ``k`` skills (one per goal) shares one goal-conditioned actor and one
goal-conditioned critic, the goal entering as a one-hot appended to the observation (what the
paper's own code did). Skill ``i`` is ``pi(obs, e_i)`` and its value ``V(obs, e_i)``; the VFS of an
observation is the vector ``[V(obs, e_1), ..., V(obs, e_k)]`` clamped to ``[0, 1]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.envs import ExplorationType
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from ..errors import UserError
from ..files import check_sha256, load_torch_file, read_json_object
from ..networks import ACTIVATIONS, with_goal_block
from ..runs import atomic_save, git_commit, write_manifest

__all__ = ["SkillLibrary", "GoalConditioned", "SkillCheckpointError", "git_commit", "nearest_block", "make_library",
           "with_goal_block", "observation_of"]

_ACTIVATIONS = ACTIVATIONS


class SkillCheckpointError(UserError, ValueError):
    """A missing, corrupt or incompatible skill checkpoint."""


def write_library(directory: Path, kind: str, lib, state: dict, manifest: dict | None, **fields) -> Path:
    """Writes a skill library's ``skills.pt`` (``config`` and ``state``) and ``manifest.json``
    (``kind``, ``k``, the config, ``fields``, ``meta``, the git commit, then ``manifest``); the
    weights are saved on the CPU, wherever the library runs."""
    state = {key: v.cpu() for key, v in state.items()}
    atomic_save({"config": lib.config(), "state_dict": state}, directory / "skills.pt")
    man = {"kind": kind, "k": lib.k, **lib.config(), **fields, "meta": lib.meta, "git_commit": git_commit()}
    man.update(manifest or {})
    write_manifest(directory / "manifest.json", man, artifacts=["skills.pt"])
    return directory


def read_library(directory: str | Path, *, map_location="cpu"):
    """``(skills.pt path, manifest.json path, manifest, checkpoint)`` of a saved library.

    Raises:
        SkillCheckpointError: a missing file, a manifest that is not a JSON object, a checkpoint
            that is unreadable or lacks ``config`` / ``state_dict``.
    """
    d = Path(directory)
    ckpt, man = d / "skills.pt", d / "manifest.json"
    if not ckpt.exists() or not man.exists():
        raise SkillCheckpointError(f"no skill checkpoint in {d} (expected skills.pt and manifest.json)")
    manifest = read_json_object(man, SkillCheckpointError, what="skill manifest")
    data = load_torch_file(ckpt, SkillCheckpointError, what="skill checkpoint", keys=("config", "state_dict"),
                           map_location=map_location)
    check_sha256(d, manifest, SkillCheckpointError)  # a readable file, but not the one saved
    return ckpt, man, manifest, data


def observation_of(skills, tensordict):
    """What ``skills`` read of an env's tensordict: its ``"observation"``, or for skills with
    ``obs_keys`` (pixel skills) the sub-tensordict of those keys."""
    keys = getattr(skills, "obs_keys", None)
    return tensordict.select(*keys) if keys else tensordict["observation"]


class StateIndependentScale(nn.Module):
    """``loc -> (loc, scale)`` with a learned, state-independent ``scale = exp(log_std)``."""

    def __init__(self, dim: int, init_log_std: float = 0.0, min_scale: float = 1e-4):
        super().__init__()
        self.log_std = nn.Parameter(torch.full((dim,), float(init_log_std)))
        self.min_scale = min_scale

    def forward(self, loc: torch.Tensor):
        return loc, self.log_std.exp().clamp_min(self.min_scale).expand_as(loc)


class GoalConditioned(nn.Module):
    """``net(cat([observation, goal, selected], -1))``: a goal-conditioned wrapper for a plain network.

    With ``select = (offset, groups, size)``, the observation slice ``[offset:]`` is read as
    ``groups`` blocks of ``size`` features (ZoneEnv: one lidar per colour) and the block of the goal
    (the goal-weighted sum of the blocks) is appended, so the network does not have to learn the
    goal's multiplicative gating of its inputs itself. ``obs_features`` keeps only the first
    features of the observation and ``goal_onehot=False`` drops the one-hot: with both, the network
    sees ``[shared features, goal block]`` only, a skill conditioned on the goal's *position*
    (ManiSkill pushing: the goal disc relative to the cube), which hindsight relabeling can train.

    With ``avoid=True`` the network is also conditioned on an avoid set (a ``[*B, k]`` multi-hot):
    it sees the multi-hot and, with ``select``, an aggregate of the avoid colours' blocks chosen by
    ``avoid_aggregate``: ``"max"`` (default) their element-wise max (ZoneEnv: one lidar showing every
    zone to stay out of); ``"nearest"`` the block with the smallest norm among the avoided colours
    and a flag that is 1 when the set is empty (the block is then zeros): for blocks that are signed
    relative positions (ManiSkill: disc centre minus cube centre), where a max of coordinates means
    nothing (:func:`nearest_block`). An absent avoid set is the empty one.
    """

    AGGREGATES = ("max", "nearest")

    def __init__(self, net: nn.Module, select: tuple[int, int, int] | None = None, *, obs_features: int | None = None,
                 goal_onehot: bool = True, avoid: bool = False, avoid_aggregate: str = "max"):
        super().__init__()
        if avoid_aggregate not in self.AGGREGATES:
            raise ValueError(f"avoid_aggregate must be one of {self.AGGREGATES}, got {avoid_aggregate!r}")
        self.net = net
        self.select = tuple(select) if select is not None else None
        self.obs_features, self.goal_onehot, self.avoid = obs_features, goal_onehot, bool(avoid)
        self.avoid_aggregate = avoid_aggregate

    @staticmethod
    def extra_features(select, *, avoid: bool = False, k: int = 0, avoid_aggregate: str = "max") -> int:
        size = 0 if select is None else int(select[2])
        flag = 1 if (avoid and select is not None and avoid_aggregate == "nearest") else 0
        return size + ((k + size + flag) if avoid else 0)

    def _blocks(self, observation: torch.Tensor) -> torch.Tensor:
        off, groups, size = self.select
        return observation[..., off : off + groups * size].unflatten(-1, (groups, size))

    def inputs(self, observation: torch.Tensor, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> torch.Tensor:
        """The network's input: ``[observation (or its first features), goal one-hot?, goal block?,
        avoid multi-hot?, avoid block?]``."""
        goal = goal.to(observation.dtype)
        parts = [observation if self.obs_features is None else observation[..., : self.obs_features]]
        if self.goal_onehot:
            parts.append(goal)
        if self.select is not None:
            parts.append((self._blocks(observation) * goal[..., None]).sum(-2))
        if self.avoid:
            avoid = torch.zeros_like(goal) if avoid is None else avoid.to(observation.dtype).expand_as(goal)
            parts.append(avoid)
            if self.select is not None and self.avoid_aggregate == "nearest":
                parts.extend(nearest_block(self._blocks(observation), avoid))
            elif self.select is not None:
                parts.append((self._blocks(observation) * avoid[..., None]).amax(-2))
        return torch.cat(parts, -1)

    def forward(self, observation: torch.Tensor, goal: torch.Tensor, avoid: torch.Tensor | None = None):
        return self.net(self.inputs(observation, goal, avoid))


def nearest_block(blocks: torch.Tensor, avoid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The avoided colours' block of smallest norm, and a flag of the empty avoid set.

    Args:
        blocks: ``[*B, k, size]`` per-colour blocks (ManiSkill: disc centre minus cube centre).
        avoid: ``[*B, k]`` multi-hot (``> 0.5``: avoided).

    Returns:
        ``(block [*B, size], empty [*B, 1])``: the nearest avoided block (zeros where nothing is
        avoided) and 1.0 where nothing is avoided, else 0.0.

    Examples:
        >>> b = torch.tensor([[[0.3, 0.0], [0.0, -0.1], [0.2, 0.2]]])
        >>> nearest_block(b, torch.tensor([[1.0, 1.0, 0.0]]))
        (tensor([[ 0.0000, -0.1000]]), tensor([[0.]]))
    """
    on = avoid > 0.5
    dist = torch.where(on, blocks.norm(dim=-1), torch.full(on.shape, float("inf"), dtype=blocks.dtype,
                                                             device=blocks.device))
    pick = torch.nn.functional.one_hot(dist.argmin(-1), on.shape[-1]).to(blocks.dtype)
    empty = ~on.any(-1, keepdim=True)
    block = (blocks * pick[..., None]).sum(-2) * (~empty).to(blocks.dtype)
    return block, empty.to(blocks.dtype)


class SkillLibrary(nn.Module):
    """``k`` goal-reaching skills: policies ``pi_i(obs)`` and values ``V_i(obs)``.

    Args:
        names: skill names, one per goal (for ZoneEnv: the goal colours).
        obs_dim: size of the flat ``"observation"``.

    Keyword Args:
        action_dim: action size (actions live in ``[-1, 1]``).
        hidden: hidden widths of the actor and of the critic MLPs.
        activation: ``"tanh"``, ``"relu"``, ``"elu"`` or ``"silu"``.
        goal_select: ``(offset, groups, size)``: also feed the goal's block of the observation
            (ZoneEnv: ``(agent_dim, num_colors, num_bins)``, the goal colour's lidar); ``None`` to
            feed only the observation and the goal one-hot.
        obs_features: feed only the first ``obs_features`` observation features (``None``: all).
        goal_onehot: feed the goal one-hot (``False`` needs ``goal_select``: the goal is then known
            only through its block, e.g. its position).
        avoid_conditioned: the skills are reach-avoid options: the networks also read an avoid set
            (``[*B, k]`` multi-hot under ``avoid_key``; see :class:`GoalConditioned`). The VFS
            (:meth:`values`) stays the plain reach values: the empty avoid set.
        avoid_aggregate: how the avoided colours' blocks reach the networks (``"max"``: their
            element-wise max, ZoneEnv's lidars; ``"nearest"``: the nearest avoided block and an
            empty-set flag, for signed relative positions; :class:`GoalConditioned`).
        inside_threshold: with ``goal_select``, the value is exactly 1 where the goal's block
            reaches this level (ZoneEnv: ``exp(-lidar_gain * zone_radius)``, i.e. the robot is
            inside a zone of the goal colour): the sparse reach value of a state that satisfies
            the goal, which the critic never sees in training (reaching is terminal).
        observation_key, goal_key, action_key: tensordict keys of the TorchRL modules.
        meta: free-form metadata stored in the manifest (env config, observation layout, ...).

    Examples:
        >>> lib = SkillLibrary(["black", "red", "white", "yellow"], obs_dim=45)
        >>> obs = torch.zeros(8, 45)
        >>> lib.values(obs).shape               # the VFS: one value per skill
        torch.Size([8, 4])
        >>> lib.act(obs, torch.tensor([1] * 8)).shape   # deterministic action of skill "red"
        torch.Size([8, 2])
    """

    def __init__(
        self,
        names: Sequence[str],
        obs_dim: int,
        *,
        action_dim: int = 2,
        hidden: Sequence[int] = (256, 256),
        activation: str = "tanh",
        goal_select: tuple[int, int, int] | None = None,
        obs_features: int | None = None,
        goal_onehot: bool = True,
        avoid_conditioned: bool = False,
        avoid_aggregate: str = "max",
        inside_threshold: float | None = None,
        observation_key="observation",
        goal_key="goal",
        avoid_key="avoid",
        action_key="action",
        meta: dict | None = None,
    ):
        super().__init__()
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.names = tuple(names)
        if len(self.names) < 1 or len(set(self.names)) != len(self.names):
            raise ValueError(f"skill names must be distinct and non-empty, got {self.names}")
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)
        self.hidden, self.activation = tuple(int(h) for h in hidden), activation
        self.goal_select = tuple(int(v) for v in goal_select) if goal_select is not None else None
        if self.goal_select is not None and len(self.goal_select) != 3:
            raise ValueError("goal_select must be (offset, groups, size)")
        if self.goal_select is not None and self.goal_select[1] != len(names):
            raise ValueError(f"goal_select has {self.goal_select[1]} groups for {len(names)} skills")
        if not goal_onehot and self.goal_select is None:
            raise ValueError("goal_onehot=False needs goal_select (the goal must reach the networks somehow)")
        self.obs_features = int(obs_features) if obs_features is not None else None
        if self.obs_features is not None and not 0 < self.obs_features <= self.obs_dim:
            raise ValueError(f"obs_features must be in [1, {self.obs_dim}], got {obs_features}")
        self.goal_onehot = bool(goal_onehot)
        self.avoid_conditioned = bool(avoid_conditioned)
        if avoid_aggregate not in GoalConditioned.AGGREGATES:
            raise ValueError(f"avoid_aggregate must be one of {GoalConditioned.AGGREGATES}, got {avoid_aggregate!r}")
        self.avoid_aggregate = avoid_aggregate
        if inside_threshold is not None and self.goal_select is None:
            raise ValueError("inside_threshold needs goal_select (it reads the goal's block)")
        self.inside_threshold = float(inside_threshold) if inside_threshold is not None else None
        self.keys = {"observation": observation_key, "goal": goal_key, "avoid": avoid_key, "action": action_key}
        self.meta = dict(meta or {})
        act = _ACTIVATIONS[activation]
        n_in = ((self.obs_features or self.obs_dim) + (self.k if self.goal_onehot else 0)
                + GoalConditioned.extra_features(self.goal_select, avoid=self.avoid_conditioned, k=self.k,
                                                avoid_aggregate=self.avoid_aggregate))
        actor_mlp = MLP(in_features=n_in, out_features=self.action_dim, num_cells=list(self.hidden),
                        activation_class=act)
        critic_mlp = MLP(in_features=n_in, out_features=1, num_cells=list(self.hidden), activation_class=act)
        for mlp, last_gain in ((actor_mlp, 0.01), (critic_mlp, 1.0)):
            linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
            for i, layer in enumerate(linears):
                nn.init.orthogonal_(layer.weight, last_gain if i == len(linears) - 1 else 2**0.5)
                nn.init.zeros_(layer.bias)
        gc = dict(obs_features=self.obs_features, goal_onehot=self.goal_onehot, avoid=self.avoid_conditioned,
                  avoid_aggregate=self.avoid_aggregate)
        self.actor_net = GoalConditioned(nn.Sequential(actor_mlp, StateIndependentScale(self.action_dim)),
                                         self.goal_select, **gc)
        self.critic_net = GoalConditioned(critic_mlp, self.goal_select, **gc)

    # ----- sizes --------------------------------------------------------------------------------
    @property
    def k(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown skill {name!r}; skills: {', '.join(self.names)}") from None

    def one_hot(self, skill: torch.Tensor) -> torch.Tensor:
        """``[*B]`` skill indices -> ``[*B, k]`` float one-hot."""
        return torch.nn.functional.one_hot(skill.long(), self.k).float()

    # ----- direct tensor API --------------------------------------------------------------------
    def _check_obs(self, obs: torch.Tensor) -> None:
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation has {obs.shape[-1]} features, the skills expect {self.obs_dim}")

    def at_goal(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``[*B]`` bool: the goal's block reaches ``inside_threshold`` (all false without one)."""
        if self.inside_threshold is None:
            return torch.zeros(obs.shape[:-1], dtype=torch.bool, device=obs.device)
        block = (self.critic_net._blocks(obs) * goal.to(obs.dtype)[..., None]).sum(-2)
        return block.amax(-1) >= self.inside_threshold

    def values(self, obs: torch.Tensor, *, clamp: bool = True) -> torch.Tensor:
        """The VFS: ``[*B, obs_dim] -> [*B, k]`` reach values of every skill (clamped to [0, 1];
        1 at the goal with ``inside_threshold``)."""
        self._check_obs(obs)
        eye = torch.eye(self.k, dtype=obs.dtype, device=obs.device)
        o = obs.unsqueeze(-2).expand(*obs.shape[:-1], self.k, self.obs_dim)
        g = eye.expand(*obs.shape[:-1], self.k, self.k)
        v = self.critic_net(o, g).squeeze(-1)
        v = torch.where(self.at_goal(o, g), torch.ones_like(v), v)
        return v.clamp(0.0, 1.0) if clamp else v

    def value(self, obs: torch.Tensor, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> torch.Tensor:
        """Value of the goal given as a ``[*B, k]`` one-hot (and an avoid multi-hot): ``[*B]``
        (unclamped; 1 at the goal with ``inside_threshold``)."""
        self._check_obs(obs)
        v = self.critic_net(obs, goal, self._avoid(avoid)).squeeze(-1)
        return torch.where(self.at_goal(obs, goal), torch.ones_like(v), v)

    def _avoid(self, avoid: torch.Tensor | None) -> torch.Tensor | None:
        if avoid is not None and not self.avoid_conditioned:
            if bool((avoid > 0.5).any()):
                raise ValueError("these skills are not avoid-conditioned; an avoid set needs reach-avoid skills "
                                 "(SkillLibrary(avoid_conditioned=True))")
            return None
        return avoid

    def act(self, obs: torch.Tensor, skill: torch.Tensor, avoid: torch.Tensor | None = None, *,
            deterministic: bool = True) -> torch.Tensor:
        """Action of skill ``skill`` (``[*B]`` indices or ``[*B, k]`` one-hot), optionally avoiding
        the colours of ``avoid`` (``[*B, k]`` multi-hot; reach-avoid skills only): ``[*B, action_dim]``."""
        self._check_obs(obs)
        goal = skill if skill.shape[-1:] == (self.k,) and skill.dim() == obs.dim() else self.one_hot(skill)
        loc, scale = self.actor_net(obs, goal.to(obs.dtype), self._avoid(avoid))
        if deterministic:
            return torch.tanh(loc)
        return TanhNormal(loc, scale, low=-1.0, high=1.0, tanh_loc=False).sample()

    # ----- TorchRL modules ----------------------------------------------------------------------
    def make_actor(self, spec=None) -> ProbabilisticActor:
        """A ``ProbabilisticActor`` (TanhNormal on [-1, 1]) over ``(observation, goal) -> action``,
        sharing this library's parameters; writes ``action_log_prob``."""
        if spec is None:
            spec = Bounded(-1.0, 1.0, shape=(self.action_dim,))
        module = TensorDictModule(self.actor_net, in_keys=self._in_keys(), out_keys=["loc", "scale"])
        return ProbabilisticActor(
            module, in_keys=["loc", "scale"], out_keys=[self.keys["action"]], spec=spec,
            distribution_class=TanhNormal,
            distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False},
            return_log_prob=True, default_interaction_type=ExplorationType.RANDOM,
        )

    def make_critic(self) -> ValueOperator:
        """A ``ValueOperator`` over ``(observation, goal) -> state_value`` sharing the parameters."""
        return ValueOperator(self.critic_net, in_keys=self._in_keys())

    def _in_keys(self) -> list:
        keys = [self.keys["observation"], self.keys["goal"]]
        return keys + [self.keys["avoid"]] if self.avoid_conditioned else keys

    def init_from(self, other: "SkillLibrary") -> None:
        """Copies ``other``'s weights into this library (a warm start), for a library that only
        appends inputs (e.g. reach skills -> reach-avoid options): parameters of equal shape are
        copied; an input layer that is wider here gets ``other``'s weights in its first columns
        and zeros in the new ones, so the new library starts out acting exactly like ``other``.

        Raises:
            ValueError: the architectures differ otherwise.
        """
        mine, theirs = self.state_dict(), other.state_dict()
        if set(mine) != set(theirs):
            raise ValueError("cannot warm-start: the two libraries have different parameters")
        for name, src in theirs.items():
            dst = mine[name]
            if dst.shape == src.shape:
                dst.copy_(src)
            elif dst.dim() == 2 and dst.shape[0] == src.shape[0] and dst.shape[1] > src.shape[1]:
                dst.zero_()
                dst[:, : src.shape[1]] = src
            else:
                raise ValueError(f"cannot warm-start {name}: shape {tuple(src.shape)} -> {tuple(dst.shape)}")

    # ----- persistence --------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        return {"names": list(self.names), "obs_dim": self.obs_dim, "action_dim": self.action_dim,
                "hidden": list(self.hidden), "activation": self.activation,
                "goal_select": list(self.goal_select) if self.goal_select else None,
                "obs_features": self.obs_features, "goal_onehot": self.goal_onehot,
                "avoid_conditioned": self.avoid_conditioned, "avoid_aggregate": self.avoid_aggregate,
                "inside_threshold": self.inside_threshold}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], *, meta: dict | None = None) -> "SkillLibrary":
        """A fresh library of the architecture :meth:`config` describes (``KeyError``, ``TypeError``
        or ``ValueError`` on a bad one)."""
        return cls(cfg["names"], cfg["obs_dim"], action_dim=cfg["action_dim"], hidden=cfg["hidden"],
                   activation=cfg["activation"], goal_select=cfg.get("goal_select"),
                   obs_features=cfg.get("obs_features"), goal_onehot=cfg.get("goal_onehot", True),
                   avoid_conditioned=cfg.get("avoid_conditioned", False),
                   avoid_aggregate=cfg.get("avoid_aggregate", "max"),
                   inside_threshold=cfg.get("inside_threshold"), meta=meta)

    def save(self, directory: str | Path, *, manifest: dict | None = None, dtype: torch.dtype | None = None) -> Path:
        """Writes ``skills.pt`` and ``manifest.json`` (architecture, ``meta``, and ``manifest``)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        state = {k: (v.to(dtype) if dtype is not None and v.is_floating_point() else v)
                 for k, v in self.state_dict().items()}
        return write_library(d, "torchrl_stl.SkillLibrary", self, state, manifest)

    @classmethod
    def load(cls, directory: str | Path, *, env=None, map_location="cpu") -> "SkillLibrary":
        """Loads a saved library; with ``env`` (a ZoneEnv-like env), checks it fits its observations.

        Raises:
            SkillCheckpointError: missing files, or a library incompatible with ``env``.
        """
        ckpt, man, manifest, data = read_library(directory, map_location=map_location)
        try:
            lib = cls.from_config(data["config"], meta=manifest.get("meta"))
            state = {k: v.float() if v.is_floating_point() else v for k, v in data["state_dict"].items()}
            lib.load_state_dict(state)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            raise SkillCheckpointError(f"{ckpt}: not a valid skill checkpoint ({type(e).__name__}: "
                                       f"{str(e).splitlines()[0] if str(e) else e!r})") from None
        lib.manifest = manifest
        lib.manifest_path = str(man)
        if env is not None:
            lib.check_env(env)
        return lib

    def check_env(self, env) -> None:
        """Raises :class:`SkillCheckpointError` unless ``env``'s observations and goals fit."""
        obs_dim = env.observation_spec["observation"].shape[-1]
        problems = []
        if obs_dim != self.obs_dim:
            problems.append(f"observation size {obs_dim} != {self.obs_dim}")
        names = getattr(env, "names", None)  # a goal env's region names (RegionGoalEnv, ZoneEnv)
        if names is not None and tuple(names) != self.names:
            problems.append(f"goals {tuple(names)} != skills {self.names}")
        layout = self.meta.get("observation_layout")
        blocks = getattr(env, "observation_blocks", None)  # optional goal-env piece: (offset, groups, size)
        if layout and blocks is not None:
            here = {"num_bins": blocks[2], "agent_dim": blocks[0]}
            for key, val in here.items():
                if key in layout and layout[key] != val:
                    problems.append(f"{key} {val} != {layout[key]}")
        if problems:
            raise SkillCheckpointError("skill checkpoint does not fit this env: " + "; ".join(problems))


def make_library(cfg, env) -> SkillLibrary:
    """The goal-conditioned actor / critic library for ``env`` (ZoneEnv's goal mode, or any env's
    :class:`~torchrl_stl.envs.RegionGoalEnv`: the skills read its ``"observation"`` and a goal
    one-hot over its regions), described for the recipes that load it; ``cfg`` is a
    :class:`~torchrl_stl.recipes.skill_training.SkillTrainConfig`."""
    names = tuple(env.names)
    obs_dim = int(env.observation_spec["observation"].shape[-1])
    layout = {"obs_dim": obs_dim, "colors": list(names), "goal": "one-hot appended, goal order"}
    select = None
    blocks = getattr(env, "observation_blocks", None)  # optional goal-env piece: one block per region
    if blocks is not None:
        layout.update(agent_dim=blocks[0], num_bins=blocks[2])
        select = tuple(blocks) if cfg.goal_lidar else None
    meta = {"env_name": cfg.env_name, "env": dict(cfg.env), "observation_layout": layout, "gamma": cfg.gamma}
    if cfg.defaults:
        meta["defaults"] = dict(cfg.defaults)
    if cfg.avoid_prob > 0:
        layout["avoid"] = "multi-hot appended" + (", then the max of the avoid colours' lidars" if select else "")
    inside = None
    if cfg.inside_value:
        if select is None or getattr(env, "inside_value", None) is None:
            raise ValueError("inside_value needs the goal's observation block (goal_lidar=True) and a goal env with "
                             "observation_blocks and inside_value (env 'zones')")
        inside = float(env.inside_value)
    return SkillLibrary(names, obs_dim, action_dim=env.action_spec.shape[-1], hidden=cfg.hidden,
                        activation=cfg.activation, goal_select=select, avoid_conditioned=cfg.avoid_prob > 0,
                        inside_threshold=inside, meta=meta)
