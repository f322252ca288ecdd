"""What the zone-task envs share: goal colours, the reach outcome, and the layout sampler's test.

:class:`ZoneTaskEnv` is the base of :class:`~torchrl_stl.envs.ZoneEnv` and
:class:`~torchrl_stl.envs.maniskill.ManiSkillZonesEnv`: a robot (or a cube) that is ``"inside"``
zones of named colours, a goal colour (``None``, ``"random"`` per episode or a fixed name), reward
1 and termination on entering a zone of the goal colour, truncation at a time limit.
:func:`first_clear` is the candidate test of both layout rejection samplers; :func:`detour_target`
the waypoint that takes a straight push around avoided zones.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torchrl.envs import EnvBase

__all__ = ["ZoneTaskEnv", "check_goal", "goal_outcome", "first_clear", "detour_target", "disc_margin", "DiscSignal",
           "brake_with_env", "retreat_with_env", "detour_with_env", "zone_layout", "draw_zones"]


def check_goal(goal: str | None, colors: Sequence[str]) -> None:
    """``ValueError`` unless ``goal`` is ``None``, ``"random"`` or one of ``colors``."""
    if goal is not None and goal != "random" and goal not in colors:
        raise ValueError(f"goal must be None, 'random' or one of {tuple(colors)}, got {goal!r}")


def disc_margin(pos: torch.Tensor, zone_pos: torch.Tensor, radius: float) -> torch.Tensor:
    """Per colour, ``radius - distance to the nearest zone of that colour`` (positive inside): the
    region signal of the zone envs.

    Inside is ``dist <= radius`` (the envs' own ``"inside"`` test): where the body is inside, the
    channel is at least the smallest positive normal float of the dtype, elsewhere strictly
    negative, so "inside" is exactly "channel > 0".

    Args:
        pos: ``[*B, 2]`` tracked positions (the robot in ZoneEnv, the cube in ManiSkill).
        zone_pos: ``[*B, C, Z, 2]`` zone centres (``C`` colours, ``Z`` zones per colour).
        radius: zone radius (ZoneEnv 0.25, ManiSkill 0.05).

    Returns:
        ``[*B, C]`` signed margins, in ``pos``' floating dtype.

    Examples:
        >>> pos = torch.tensor([[0.0, 0.0], [0.25, 0.0], [1.0, 0.0]])
        >>> zones = torch.zeros(3, 1, 1, 2)  # one colour, one zone at the origin
        >>> (disc_margin(pos, zones, 0.25)[:, 0] > 0).tolist()
        [True, True, False]
    """
    if pos.shape[-1] != 2 or zone_pos.dim() != pos.dim() + 2 or zone_pos.shape[-1] != 2 \
            or zone_pos.shape[:-3] != pos.shape[:-1]:
        raise ValueError(f"pos must be [*B, 2] and zone_pos [*B, C, Z, 2], got {tuple(pos.shape)} and "
                         f"{tuple(zone_pos.shape)}")
    if not pos.is_floating_point():
        pos = pos.float()
    d = (pos[..., None, None, :] - zone_pos.to(pos.dtype)).norm(dim=-1).amin(-1)  # [*B, C]
    margin = radius - d
    tiny = torch.finfo(margin.dtype).tiny
    return torch.where(d <= radius, margin.clamp(min=tiny), margin.clamp(max=-tiny))


def goal_outcome(inside: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Whether the tracked body is in a zone of the goal colour.

    Args:
        inside: ``[*B, C]`` bool, in a zone of each colour.
        goal: ``[*B, C]`` one-hot goal colour.

    Returns:
        ``[*B, 1]`` bool.

    Examples:
        >>> goal_outcome(torch.tensor([[True, False]]), torch.tensor([[0.0, 1.0]]))
        tensor([[False]])
    """
    return (inside & (goal > 0.5)).any(-1, keepdim=True)


def detour_target(pos: torch.Tensor, target: torch.Tensor, centres: torch.Tensor, avoid: torch.Tensor, *,
                  clearance: float, pass_radius: float) -> torch.Tensor:
    """Where to head for so that a straight move from ``pos`` to ``target`` keeps out of avoided zones.

    The straight segment ``pos -> target`` is tested against every avoided zone centre: where it
    passes closer than ``clearance`` to one (strictly between its ends), the answer is a waypoint
    ``pass_radius`` from the first such centre along the way, perpendicular to the segment, on
    the side the segment already passes (the left one for a segment through the centre); else it is
    ``target`` itself. Asked again at every step, it leads around the zone: once past the waypoint's
    side the straight way is clear and the answer becomes the target.

    Args:
        pos: ``[B, 2]`` where the tracked body is.
        target: ``[B, 2]`` where it should go.
        centres: ``[B, C, 2]`` zone centres, one per colour.
        avoid: ``[B, C]`` multi-hot (``> 0.5``: avoided).
        clearance: the least distance of the straight way to an avoided centre.
        pass_radius: the waypoint's distance to the centre it goes around (``>= clearance``).

    Returns:
        ``[B, 2]``.

    Examples:
        >>> detour_target(torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 0.0]]), torch.tensor([[[0.5, 0.01]]]),
        ...               torch.ones(1, 1), clearance=0.1, pass_radius=0.2)
        tensor([[ 0.5000, -0.1900]])
    """
    d = target - pos
    length = d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    u = d / length
    along = ((centres - pos[:, None, :]) * u[:, None, :]).sum(-1)                   # [B, C]
    nearest = pos[:, None, :] + torch.minimum(along.clamp(min=0.0), length)[..., None] * u[:, None, :]
    off = nearest - centres                                                          # centre -> the way
    blocking = (avoid > 0.5) & (off.norm(dim=-1) < clearance) & (along > 0) & (along < length)
    if not bool(blocking.any()):
        return target
    first = torch.where(blocking, along, torch.full_like(along, float("inf"))).argmin(-1)
    pick = first[:, None, None].expand(-1, 1, 2)
    centre, side_of = centres.gather(1, pick)[:, 0], off.gather(1, pick)[:, 0]
    left = torch.stack([-u[:, 1], u[:, 0]], -1)
    side = torch.where((side_of * left).sum(-1, keepdim=True) >= 0, 1.0, -1.0)
    return torch.where(blocking.any(-1, keepdim=True), centre + side * left * pass_radius, target)


def first_clear(cand: torch.Tensor, anchor: torch.Tensor, anchor_sep: float, placed: torch.Tensor | None,
                sep: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The first candidate position at least ``anchor_sep`` from ``anchor`` and ``sep`` from every
    position ``placed`` so far: one round of a layout rejection sampler.

    Args:
        cand: ``[b, K, 2]`` candidate positions per row.
        anchor: ``[b, 2]`` (the robot, or the cube).
        anchor_sep: the least distance to the anchor.
        placed: ``[b, j, 2]`` positions already placed, or ``None`` (none yet).
        sep: the least distance between placed positions.

    Returns:
        ``(chosen [b, 2], found [b])``: where no candidate is clear, ``chosen`` is the first one and
        ``found`` is ``False``.
    """
    ok = (cand - anchor[:, None]).norm(dim=-1) >= anchor_sep
    if placed is not None and placed.shape[1]:
        ok &= (torch.cdist(cand, placed) >= sep).all(-1)
    first = ok.to(torch.int8).argmax(-1)
    return cand[torch.arange(cand.shape[0]), first], ok.any(-1)


class ZoneTaskEnv(EnvBase):
    """Base of the zone-task envs: colours, a goal colour, and the outcome of a step.

    A subclass sets ``colors`` (and calls :meth:`_init_goal`), keeps a ``torch.Generator`` ``rng``
    for the goal draws, and builds its step from :meth:`_outcome`.

    Attributes:
        position_key: the state key of the body the tasks move into the zones.
        zone_radius: the zones' radius (metres).
    """

    position_key = "robot_pos"
    zone_radius = 0.25

    @property
    def names(self) -> tuple[str, ...]:
        """The goal env's region names, in the order of its goal one-hot (the colours)."""
        return self.colors

    def _init_goal(self, goal: str | None, colors: Sequence[str]) -> None:
        check_goal(goal, colors)
        self.colors = tuple(colors)
        self.num_colors = len(self.colors)
        self.goal = goal

    def _init_avoid(self, avoid: str | None, avoid_prob: float, goal: str | None) -> None:
        """Checks and sets ``avoid`` (``None`` or ``"random"``: an avoid set drawn per episode among
        the non-goal colours, each with probability ``avoid_prob``; needs a goal)."""
        if avoid not in (None, "random"):
            raise ValueError(f"avoid must be None or 'random', got {avoid!r}")
        if avoid is not None and goal is None:
            raise ValueError("avoid='random' needs a goal (goal='random' or a colour)")
        if not 0.0 <= avoid_prob <= 1.0:
            raise ValueError(f"avoid_prob must be in [0, 1], got {avoid_prob}")
        self.avoid, self.avoid_prob = avoid, float(avoid_prob)

    @property
    def goal_conditioned(self) -> bool:
        """Whether the env has a goal colour (reward and termination on reaching it)."""
        return self.goal is not None

    def _draw_goal(self, n: int) -> torch.Tensor:
        """``n`` one-hot goals ``[n, C]`` (float32, on the env's device): drawn from ``rng`` for
        ``goal="random"``, else the fixed colour (colour 0 without a goal)."""
        if self.goal == "random":
            g = torch.randint(self.num_colors, (n,), generator=self.rng, device=self.rng.device)
        else:
            g = torch.full((n,), self.colors.index(self.goal) if self.goal else 0, device=self.rng.device)
        return torch.nn.functional.one_hot(g, self.num_colors).to(device=self.device, dtype=torch.float32)

    def _draw_avoid(self, goal: torch.Tensor) -> torch.Tensor:
        """``[n, C]`` avoid multi-hot for the goals ``goal [n, C]``: each non-goal colour with
        probability ``avoid_prob``, drawn from ``rng`` (all zeros without ``avoid``)."""
        if self.avoid is None:
            return torch.zeros_like(goal)
        draw = torch.rand(goal.shape, generator=self.rng, device=self.rng.device) < self.avoid_prob
        return (draw.to(goal.device) & (goal < 0.5)).to(torch.float32)

    def next_task(self, inside: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The next task of a skill chain where the last one ended: ``(goal [n, C], avoid [n, C] or
        None)`` for ``inside [n, C]``: a goal drawn among the zones the tracked object is not in and,
        with ``avoid``, each other colour avoided with probability ``avoid_prob``, never the goal or
        a zone the object is in."""
        free = (~inside).float()
        goal = torch.nn.functional.one_hot(torch.multinomial(free, 1, generator=generator).squeeze(-1),
                                           self.num_colors).float()
        if self.avoid is None:
            return goal, None
        draw = torch.rand(goal.shape, generator=generator) < self.avoid_prob
        return goal, (draw & (goal < 0.5) & ~inside).float()

    def _outcome(self, reached: torch.Tensor, reward: torch.Tensor, time_out: torch.Tensor) -> dict:
        """The step's ``reward``, ``terminated`` (``reached``), ``truncated`` (``time_out`` unless
        reached) and ``done``, each ``[*B, 1]``."""
        truncated = time_out & ~reached
        return {"reward": reward, "terminated": reached, "truncated": truncated, "done": reached | truncated}


# ----- the pieces of the zone envs' contracts (torchrl_stl.envs.registry) ---------------------------
class DiscSignal:
    """The region signal of a zone env (its contract's): :func:`disc_margin` of the tracked body."""

    def __init__(self, position_key: str, radius: float):
        self.position_key, self.radius = position_key, float(radius)

    def __call__(self, td) -> torch.Tensor:
        return disc_margin(td[self.position_key], td["zone_pos"], self.radius)


def brake_with_env(env, td):
    """A zone env's contract ``hold_action``: the env's own brake."""
    return env.brake_action(td)


def retreat_with_env(env, td, regions):
    """A zone env's contract ``retreat_action``: the env's own retreat."""
    return env.retreat_action(td, regions)


def detour_with_env(env, td, goal, avoid):
    """A zone env's contract ``detour_observation``: the env's own detour."""
    return env.detour_observation(td, goal, avoid)


def zone_layout(td) -> dict:
    """A zone env's contract ``layout``: the zone centres and the start heading (0 without one)."""
    heading = td["robot_heading"] if "robot_heading" in td.keys() else torch.zeros(td.batch_size, device=td.device)
    return {"zone_pos": td["zone_pos"], "heading": heading}


def draw_zones(ax, layout, *, names, arena: float, zone_radius: float):
    """A zone env's contract ``draw``: the walls and the discs of ``layout``."""
    from .zone_drawing import draw_zone_layout

    draw_zone_layout(ax, layout["zone_pos"], names=names, arena=arena, zone_radius=zone_radius)
