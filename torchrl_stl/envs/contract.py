"""The environment contract: what the library needs from a low-level env, and nothing more.

Any TorchRL :class:`~torchrl.envs.EnvBase` can be planned on once it is described by an
:class:`EnvContract`: a factory of the batched env, the names of its regions (the propositions a
formula talks about), and a per-step signal saying which regions hold, which is the env's own
physical ground truth (its geometry, its thresholds: the library never assumes discs or a 2-D
world). Everything else is optional and has a sensible behaviour when absent: a hold action for
skills that stop at their goal, a retreat action for the value shield, a 2-D position and a layout
drawing for pictures, default execution settings. ZoneEnv and the ManiSkill push task are two
instances (``torchrl_stl.envs.registry``); a user's env is a third::

    contract = EnvContract(
        name="my_maze",
        regions=("kitchen", "hall", "garden"),
        make_env=lambda batch, *, seed, device="cpu": MyMazeEnv(batch, seed=seed, device=device),
        region_signal="in_region",          # a [*B, 3] bool (or signed float) key of the env's tensordict
        position="pos",                     # optional: [*B, 2], for pictures
    )
    register_env(contract)                  # then --env my_maze, or --env my_package.envs:contract

The contract's callables receive the low-level env's tensordict (what its ``reset`` returns, or the
``"next"`` tensordict of its ``step``; the action callables get the env first) and return tensors of
that batch.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import torch
from tensordict import TensorDictBase

from ..errors import UserError, one_line

__all__ = ["EnvContract", "EnvContractError", "DEFAULT_SETTINGS", "register_env", "unregister_env", "get_env",
           "env_names", "is_registered", "env_reference"]

# The execution settings every contract has (its ``defaults`` override them):
#   tau            low-level steps per high-level step (one option)
#   horizon        high-level steps of an episode
#   batch          episodes run at once by evaluate / collect
#   on_reach       "continue" (a skill's policy keeps acting at its goal) or "hold" (needs hold_action)
#   shield         value threshold of SkillEnv's shield (None: no shield)
#   skill_max_steps  low-level steps of a skill evaluation episode
#   eps_reach, eps_avoid  the thresholds of the task templates' reach / avoid predicates on the VFS
DEFAULT_SETTINGS: Mapping[str, Any] = {"tau": 100, "horizon": 24, "batch": 16, "on_reach": "continue", "shield": None,
                                       "skill_max_steps": 500, "eps_reach": 0.9, "eps_avoid": 0.2}


class EnvContractError(UserError, ValueError):
    """An env contract that is malformed, unknown (not registered), or that an env does not meet."""


def _reader(what: str, value) -> Callable | None:
    """A key (str or tuple) as a callable ``td -> td[key]``; a callable as itself."""
    if value is None or callable(value):
        return value
    if isinstance(value, (str, tuple)):
        return _KeyReader(value)
    raise EnvContractError(f"EnvContract.{what} must be a tensordict key or a callable, got {type(value).__name__}")


@dataclass(frozen=True)
class _KeyReader:
    key: Any

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        return td[self.key]


@dataclass(frozen=True)
class EnvContract:
    """What the library needs from a low-level env (see the module docstring).

    Attributes:
        name: the env's name (``--env NAME`` once registered; saved with skills trained on it).
        regions: the names of the regions (propositions), in the order of :attr:`region_signal`'s
            last dimension. The skills' goals are these names (``skills.names`` must be among them).
        make_env: ``make_env(batch, *, seed, device="cpu", **env_kwargs) -> EnvBase``: the batched
            low-level env (batch size ``[batch]``) without a goal and without a time limit; its
            tensordicts hold the skills' observation (``"observation"`` for the library's skills).
        region_signal: which regions hold at a step: a key of the env's tensordict, or a callable
            ``td -> [*B, C]``, bool (holds) or floating (holds where ``> 0``: a signed margin such as
            "radius minus distance", which gives the ground truth a robustness in the env's units).
            This is the ground truth of every metric: the formula is judged on it at every
            low-level step.
        make_goal_env: ``make_goal_env(batch, *, goal, max_steps, seed, device="cpu", **env_kwargs)``:
            the goal-conditioned env that ``train-skills`` trains on (``goal``: ``"random"`` per
            episode or a region name; reward 1 on reaching it). ``None``: the generic one,
            :class:`~torchrl_stl.envs.RegionGoalEnv` over :attr:`make_env` (goals, rewards and
            terminations from the region signal). A goal env may also say how its observation is laid
            out for the skill networks: ``observation_blocks`` ``(offset, groups, size)``, one block of
            ``size`` features per region after ``offset`` (the networks then read the goal's block), and
            ``inside_value``, that block's peak while inside the region (ZoneEnv: its lidars).
        hold_action: ``(env, td) -> [*B, A]`` an action that keeps the robot where it is (a brake),
            for skills that hold at their goal (``on_reach="hold"``); ``env`` is the low-level env.
            ``None``: such options are refused.
        retreat_action: ``(env, td, regions [*B, C] one-hot) -> [*B, A]``: straight away from a
            region, for the value shield; ``None``: the shield negates the region's reach skill.
        detour_observation: ``(env, td, goal, avoid) -> observation``: what a reach-avoid skill
            should see so that it goes around avoided regions (ManiSkill's waypoint); ``None``: none.
        position: ``td -> [*B, 2]`` (or a key): a 2-D position for pictures. ``None``: no pictures.
        layout: ``td -> dict of [*B, ...] tensors``: what pictures draw besides the trail
            (ZoneEnv: the zone centres); read once at the start of an episode.
        draw: ``draw(ax, layout, *, names)``: draws one episode's ``layout`` (``[...]`` tensors of
            that episode) on a matplotlib axis; ``None``: pictures show the trail alone, coloured
            by the region that holds.
        defaults: execution settings (:data:`DEFAULT_SETTINGS` keys); a skill library's own
            ``meta["defaults"]`` override them (:meth:`defaults_for`).
        env_kwargs: keyword arguments :attr:`make_env` always gets (e.g. no time limit).
        one_simulator: the env's episodes share one simulator, re-seeded per batch with
            ``env.set_seed`` (building it costs far more than a reset: ManiSkill's CPU backend).
        skill_algo: how ``train-skills`` trains skills on it: ``"ppo"`` or ``"her"``.
        picture: ``{"arena": half-width, "zone_radius": r, "heading": bool}`` for :attr:`draw`.
    """

    name: str
    regions: tuple
    make_env: Callable
    region_signal: Any
    make_goal_env: Callable | None = None
    hold_action: Callable | None = None
    retreat_action: Callable | None = None
    detour_observation: Callable | None = None
    position: Any = None
    layout: Callable | None = None
    draw: Callable | None = None
    defaults: Mapping = field(default_factory=dict)
    env_kwargs: Mapping = field(default_factory=dict)
    one_simulator: bool = False
    skill_algo: str = "ppo"
    picture: Mapping = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise EnvContractError(f"EnvContract.name must be a non-empty string, got {self.name!r}")
        regions = tuple(self.regions) if isinstance(self.regions, Sequence) and not isinstance(self.regions, str) \
            else None
        if not regions or not all(isinstance(r, str) and r for r in regions) or len(set(regions)) != len(regions):
            raise EnvContractError(f"EnvContract.regions must be distinct non-empty names, got {self.regions!r}")
        object.__setattr__(self, "regions", regions)
        if not callable(self.make_env):
            raise EnvContractError(f"EnvContract.make_env must be callable, got {type(self.make_env).__name__}")
        object.__setattr__(self, "region_signal", _reader("region_signal", self.region_signal))
        if self.region_signal is None:
            raise EnvContractError("EnvContract.region_signal is required (a key or a callable)")
        object.__setattr__(self, "position", _reader("position", self.position))
        for name in ("make_goal_env", "hold_action", "retreat_action", "detour_observation", "layout", "draw"):
            value = getattr(self, name)
            if value is not None and not callable(value):
                raise EnvContractError(f"EnvContract.{name} must be callable or None, got {type(value).__name__}")
        unknown = sorted(set(self.defaults) - set(DEFAULT_SETTINGS))
        if unknown:
            raise EnvContractError(f"EnvContract.defaults: unknown settings {unknown}; known: {list(DEFAULT_SETTINGS)}")
        if self.skill_algo not in ("ppo", "her"):
            raise EnvContractError(f"EnvContract.skill_algo must be 'ppo' or 'her', got {self.skill_algo!r}")
        on_reach = self.settings["on_reach"]
        if on_reach not in ("continue", "hold"):
            raise EnvContractError(f"EnvContract.defaults on_reach must be 'continue' or 'hold', got {on_reach!r}")
        if on_reach == "hold" and self.hold_action is None:
            raise EnvContractError(f"env {self.name!r}: defaults on_reach='hold' needs a hold_action")

    # ----- what the recipes read --------------------------------------------------------------
    @property
    def settings(self) -> dict:
        """:data:`DEFAULT_SETTINGS` updated with the contract's :attr:`defaults`."""
        return {**DEFAULT_SETTINGS, **self.defaults}

    def defaults_for(self, skills=None) -> dict:
        """:attr:`settings` updated with ``skills.meta["defaults"]`` (the skills' own, written by the
        recipe that trained them: e.g. reach-avoid skills hold at the goal)."""
        own = {} if skills is None else dict(getattr(skills, "meta", {}).get("defaults", {}))
        return {**self.settings, **{k: v for k, v in own.items() if k in DEFAULT_SETTINGS}}

    def make(self, batch: int, *, seed: int, device="cpu", **kwargs):
        """The goal-free low-level env (:attr:`make_env` with :attr:`env_kwargs`), checked to be batched."""
        env = self.make_env(int(batch), seed=seed, device=device, **{**kwargs, **self.env_kwargs})
        if tuple(env.batch_size) != (int(batch),):
            raise EnvContractError(f"env {self.name!r}: make_env({batch}) gave batch size {tuple(env.batch_size)}, "
                                   f"expected ({batch},)")
        return env

    def make_goal(self, batch: int, *, goal, max_steps: int | None, seed: int, device="cpu", **kwargs):
        """The goal-conditioned env of skill training (:attr:`make_goal_env`, else a
        :class:`~torchrl_stl.envs.RegionGoalEnv`; ``avoid="random", avoid_prob=p`` in ``kwargs``
        turn avoid sets on)."""
        if self.make_goal_env is None:  # the generic one, from the region signal
            from .goal_env import make_region_goal_env

            return make_region_goal_env(self, int(batch), goal=goal, max_steps=max_steps, seed=seed, device=device,
                                        **kwargs)
        return self.make_goal_env(int(batch), goal=goal, max_steps=max_steps, seed=seed, device=device, **kwargs)

    def signal(self, td: TensorDictBase, indices: torch.Tensor | None = None) -> torch.Tensor:
        """``[*B, C]`` float: the region signal of ``td``, positive where a region holds (a bool
        signal becomes ``+1`` / ``-1``); with ``indices`` only those regions, in that order."""
        sig = torch.as_tensor(self.region_signal(td))
        if sig.shape[-1] != len(self.regions):
            raise EnvContractError(f"env {self.name!r}: region_signal gave {sig.shape[-1]} regions, the contract "
                                   f"names {len(self.regions)} ({', '.join(self.regions)})")
        if sig.dtype == torch.bool:
            sig = sig.float() * 2.0 - 1.0
        elif not sig.is_floating_point():
            raise EnvContractError(f"env {self.name!r}: region_signal must be bool or floating, got {sig.dtype}")
        return sig if indices is None else sig.index_select(-1, indices.to(sig.device))

    def indices_of(self, names: Sequence[str]) -> torch.Tensor:
        """The region indices of ``names`` (a skill library's goals), ``EnvContractError`` for one that is not a region."""
        missing = [n for n in names if n not in self.regions]
        if missing:
            raise EnvContractError(f"env {self.name!r} has no region named {', '.join(map(repr, missing))} "
                                   f"(its regions: {', '.join(self.regions)})")
        return torch.tensor([self.regions.index(n) for n in names], dtype=torch.long)

    def replace(self, **changes) -> "EnvContract":
        """A copy with ``changes`` (``dataclasses.replace``; checked again)."""
        return dataclasses.replace(self, **changes)


# ----- the registry ----------------------------------------------------------------------------
_REGISTRY: dict[str, EnvContract | Callable[[], EnvContract]] = {}
_ENTRY_POINTS: dict[str, str] = {}  # contract name -> the package.module:attribute it was loaded from


def register_env(contract: EnvContract | Callable[[], EnvContract], *, name: str | None = None,
                 overwrite: bool = False) -> None:
    """Makes an env known by name (``--env NAME``, ``skills.meta["env_name"]``).

    Args:
        contract: the :class:`EnvContract`, or a zero-argument callable that builds it when first
            asked for (for envs whose imports are heavy or optional, such as ManiSkill).
        name: the name (default: ``contract.name``; required for a callable).
        overwrite: replace an env registered under the same name (else an error).

    Examples:
        >>> c = EnvContract("toy", ("a", "b"), make_env=lambda batch, *, seed, device="cpu": None,
        ...                 region_signal="inside")
        >>> register_env(c); "toy" in env_names()
        True
        >>> unregister_env("toy")
    """
    if isinstance(contract, EnvContract):
        name = name or contract.name
    elif callable(contract):
        if not name:
            raise EnvContractError("register_env(callable) needs name=")
    else:
        raise EnvContractError(f"register_env takes an EnvContract or a callable, got {type(contract).__name__}")
    if ":" in name:
        raise EnvContractError(f"an env name must not contain ':' (reserved for package.module:attribute), got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise EnvContractError(f"an env named {name!r} is registered already (pass overwrite=True to replace it)")
    _REGISTRY[name] = contract


def unregister_env(name: str) -> None:
    """Forgets the env registered as ``name`` (nothing if there is none)."""
    _REGISTRY.pop(name, None)


def env_names() -> list[str]:
    """The registered env names, in registration order."""
    return list(_REGISTRY)


def is_registered(name: str) -> bool:
    """Whether ``name`` is a registered env."""
    return name in _REGISTRY


def _import_entry_point(text: str) -> Any:
    module, _, attr = text.partition(":")
    if not module or not attr:
        raise EnvContractError(f"--env {text!r}: an entry point is package.module:attribute")
    try:
        obj = importlib.import_module(module)
    except ImportError as e:
        raise EnvContractError(f"--env {text!r}: cannot import {module!r} ({one_line(e)})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise EnvContractError(f"--env {text!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def get_env(env: "str | EnvContract") -> EnvContract:
    """The contract of ``env``: a contract itself, a registered name, or an entry point
    ``package.module:attribute`` (the gymnasium convention) naming a contract or a zero-argument
    callable that returns one.

    Raises:
        EnvContractError: (a one-line :class:`~torchrl_stl.errors.UserError`) an unknown name, an
            entry point that does not import or does not give a contract.
    """
    if isinstance(env, EnvContract):
        return env
    if not isinstance(env, str) or not env:
        raise EnvContractError(f"env must be a name, package.module:attribute or an EnvContract, got {env!r}")
    if ":" in env:
        obj = _import_entry_point(env)
    elif env in _REGISTRY:
        obj = _REGISTRY[env]
    else:
        raise EnvContractError(f"unknown env {env!r}; registered: {', '.join(env_names()) or 'none'} "
                               f"(or give package.module:attribute, or register_env it)")
    if not isinstance(obj, EnvContract) and callable(obj):
        obj = obj()
    if not isinstance(obj, EnvContract):
        raise EnvContractError(f"env {env!r} is a {type(obj).__name__}, not an EnvContract")
    if ":" not in env:
        _REGISTRY[env] = obj  # built once
    else:
        _ENTRY_POINTS[obj.name] = env
    return obj


def env_reference(env: "str | EnvContract") -> str:
    """How to find ``env`` again in another process (what skills trained on it save as
    ``meta["env_name"]``): its registered name, else the ``package.module:attribute`` it was
    loaded from; ``EnvContractError`` for a contract that is neither (register it first)."""
    contract = get_env(env)
    if isinstance(env, str) and ":" in env:
        return env
    if _REGISTRY.get(contract.name) is contract:
        return contract.name
    if contract.name in _ENTRY_POINTS:
        return _ENTRY_POINTS[contract.name]
    if contract.name in _REGISTRY:
        return contract.name  # the same name, registered (e.g. rebuilt by a factory)
    raise EnvContractError(f"env {contract.name!r} is not registered: register_env(contract) so that what is "
                           f"trained on it can find it again (or load it as package.module:attribute)")
