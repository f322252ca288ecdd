"""The built-in envs as instances of the env contract: ``zones`` (ZoneEnv) and ``maniskill``.

Both are registered when :mod:`torchrl_stl.envs` is imported (ManiSkill lazily: its contract is
built, and the optional extra imported, only when it is asked for). Their region signal is the
signed margin "zone radius minus the distance of the tracked body (the robot, or the cube) to the
nearest zone of each colour", positive inside: the physical ground truth of every metric.
"""

from __future__ import annotations

import torch

from .contract import EnvContract, EnvContractError, get_env, register_env
from .zone_task import disc_margin
from .zones import ZONE_COLORS, ZoneConstants, ZoneEnv

__all__ = ["zones_contract", "maniskill_contract", "contract_of", "env_of"]


class _DiscSignal:
    """The region signal of a zone env: :func:`~torchrl_stl.envs.zone_task.disc_margin` of the tracked body."""

    def __init__(self, position_key: str, radius: float):
        self.position_key, self.radius = position_key, float(radius)

    def __call__(self, td) -> torch.Tensor:
        return disc_margin(td[self.position_key], td["zone_pos"], self.radius)


def _brake(env, td):
    return env.brake_action(td)


def _retreat(env, td, regions):
    return env.retreat_action(td, regions)


def _detour(env, td, goal, avoid):
    return env.detour_observation(td, goal, avoid)


def _zone_layout(td) -> dict:
    heading = td["robot_heading"] if "robot_heading" in td.keys() else torch.zeros(td.batch_size, device=td.device)
    return {"zone_pos": td["zone_pos"], "heading": heading}


def _draw_zones(ax, layout, *, names, arena: float, zone_radius: float):
    from .zone_drawing import draw_zone_layout

    draw_zone_layout(ax, layout["zone_pos"], names=names, arena=arena, zone_radius=zone_radius)


def _make_zones(batch: int, *, seed: int, device="cpu", **kwargs):
    return ZoneEnv([batch], goal=None, max_steps=None, seed=seed, device=device, **kwargs)


def _make_zones_goal(batch: int, *, goal, max_steps, seed: int, device="cpu", **kwargs):
    return ZoneEnv([batch], goal=goal, max_steps=max_steps, seed=seed, device=device, **kwargs)


def zones_contract(*, colors=ZONE_COLORS, radius: float = ZoneConstants.zone_radius) -> EnvContract:
    """ZoneEnv's contract: regions = the zone colours, region ``c`` holds while the robot's centre
    is within ``radius`` of a zone of colour ``c`` (the env's own ``"inside"`` test)."""
    from functools import partial

    return EnvContract(
        "zones", tuple(colors), make_env=_make_zones, make_goal_env=_make_zones_goal,
        region_signal=_DiscSignal("robot_pos", radius), hold_action=_brake, retreat_action=_retreat,
        position="robot_pos", layout=_zone_layout,
        draw=partial(_draw_zones, arena=2.4, zone_radius=ZoneConstants.zone_radius),
        defaults={"tau": 100, "horizon": 24, "batch": 100, "on_reach": "continue", "shield": None,
                  "skill_max_steps": 500, "eps_reach": 0.9, "eps_avoid": 0.2},
        picture={"arena": 2.4, "zone_radius": ZoneConstants.zone_radius, "heading": True})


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
        region_signal=_DiscSignal("cube_pos", radius), hold_action=_brake, detour_observation=_detour,
        position="cube_pos", layout=_zone_layout, draw=partial(_draw_zones, arena=0.3, zone_radius=radius),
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
