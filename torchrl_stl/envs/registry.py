"""The built-in envs as instances of the env contract: ``zones`` (ZoneEnv) and ``maniskill``.

Both are registered when :mod:`torchrl_stl.envs` is imported (ManiSkill lazily: its contract is
built, and the optional extra imported, only when it is asked for). Their region signal is the
signed margin "zone radius minus the distance of the tracked body (the robot, or the cube) to the
nearest zone of each colour", positive inside: the physical ground truth of every metric.
"""

from __future__ import annotations

import torch

from .contract import EnvContract, EnvContractError, get_env, register_env
from .zone_task import DiscSignal, brake_with_env, detour_with_env, draw_zones, zone_layout
from .zones import zones_contract

__all__ = ["zones_contract", "maniskill_contract", "contract_of", "env_of"]  # zones_contract: from .zones


def _make_maniskill(batch: int, *, seed: int, device="cpu", goal=None, max_steps=None, **kwargs):
    from .maniskill import ManiSkillZonesEnv  # optional: needs the maniskill extra

    if device is not None and torch.device(device).type == "cuda":
        kwargs.setdefault("sim_backend", "physx_cuda")  # the GPU simulator (and renderer): its tensors on CUDA
    if max_steps is not None:
        kwargs.setdefault("max_episode_steps", max_steps)
    return ManiSkillZonesEnv(batch, goal=goal, seed=seed, **kwargs)


def _make_maniskill_low(batch: int, *, seed: int, device="cpu", **kwargs):
    return _make_maniskill(batch, seed=seed, device=device, **{"max_episode_steps": 0, **kwargs})


def maniskill_contract(*, radius: float = 0.05) -> EnvContract:
    """The ManiSkill push-to-zones task's contract: regions = the disc colours, region ``c`` holds
    while the cube's centre is within ``radius`` of the disc of colour ``c``. The env itself is
    built only when asked for (the ``maniskill`` extra)."""
    from functools import partial

    from .maniskill import ZONE_COLORS as MANISKILL_COLORS  # the module imports ManiSkill itself lazily

    # ManiSkill pushes are short: V_j < 0.2 would be false at almost every start, which would leave
    # G(avoid) no say in the plan, so its avoid threshold is higher (docs/RESULTS.md)
    return EnvContract(
        "maniskill", MANISKILL_COLORS, make_env=_make_maniskill_low, make_goal_env=_make_maniskill,
        region_signal=DiscSignal("cube_pos", radius), hold_action=brake_with_env, detour_observation=detour_with_env,
        position="cube_pos", layout=zone_layout, draw=partial(draw_zones, arena=0.3, zone_radius=radius),
        defaults={"tau": 50, "horizon": 6, "batch": 1, "on_reach": "hold", "shield": None, "skill_max_steps": 50,
                  "eps_reach": 0.9, "eps_avoid": 0.7},
        one_simulator=True, skill_algo="her", picture={"arena": 0.3, "zone_radius": radius, "heading": False})


def contract_of(skills, env=None) -> EnvContract:
    """The contract of the env a skill library is for: ``env`` if given (a name, an entry point or
    a contract), else the one its ``meta["env_name"]`` names.

    Raises:
        EnvContractError: skills that do not say their env (and no ``env``), or whose env is not
            registered; or skills whose goals are not regions of the env.
    """
    if env is None:
        name = getattr(skills, "meta", {}).get("env_name")
        if name is None:
            raise EnvContractError("these skills do not say which env they are for (no meta['env_name']): "
                                   "pass the env (env=..., --env NAME)")
        try:
            contract = get_env(name)
        except EnvContractError as e:
            raise EnvContractError(f"the skills were trained on env {name!r}, which is not available here: {e}") \
                from None
    else:
        contract = get_env(env)
    contract.indices_of(skills.names)  # their goals must be regions of the env
    return contract


def env_of(skills, env=None) -> str:
    """The name of :func:`contract_of` (what results record as ``"env"``)."""
    return contract_of(skills, env).name


register_env(zones_contract())
register_env(maniskill_contract, name="maniskill")
