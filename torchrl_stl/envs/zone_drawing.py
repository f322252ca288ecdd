"""Drawings of the zone envs (ZoneEnv, ManiSkill's discs): coloured discs in a square arena, a robot
with its heading, trails coloured by segment."""

from __future__ import annotations

import math
from typing import Sequence

from ..viz import COLOR_HEX, _np, color_of

__all__ = ["plot_zones", "draw_zone_layout"]


def plot_zones(
    zone_pos,
    robot_pos=None,
    robot_heading=None,
    *,
    colors: Sequence[str] = ("black", "red", "white", "yellow"),
    trail=None,
    segments: Sequence[tuple[int, int, str]] | None = None,
    zone_radius: float = 0.25,
    metric_radius: float | None = None,
    title: str | None = None,
    ax=None,
    arena: float = 2.4,
):
    """Top-down figure of one zones layout.

    Args:
        zone_pos: ``[C, Z, 2]`` zone centres, colour-major in the order of ``colors``.
        robot_pos, robot_heading: ``[2]`` and scalar; drawn as a disc with a heading arrow.
        trail: optional ``[T, 2]`` robot positions.
        segments: optional ``(start, stop, colour)`` index ranges of ``trail`` drawn in that colour
            (e.g. one per executed skill); without it the trail is drawn in dark blue.
        metric_radius: also outline each zone at this radius (dashed), e.g. the original
            evaluation's effective 0.5.
        ax: draw into this axes instead of a new figure.
        arena: half-width of the square drawn as the walls (ZoneEnv 2.4; ManiSkill's table area
            0.25, with ``zone_radius=0.05`` and the cube as the "robot"); markers scale with it.

    Returns:
        The matplotlib figure.
    """
    import matplotlib

    if ax is None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    zones = _np(zone_pos)
    if ax is None:
        fig, ax = plt.subplots(figsize=(4.2, 4.2))
    else:
        fig = ax.figure
    sc = arena / 2.4
    ax.add_patch(Rectangle((-arena, -arena), 2 * arena, 2 * arena, fill=False, lw=2.5, color="#555555"))
    for ci, name in enumerate(colors):
        col = COLOR_HEX.get(name, name)
        for z in zones[ci]:
            ax.add_patch(Circle(tuple(z), zone_radius, color=col, alpha=0.85, ec="#333333", lw=0.6))
            if metric_radius:
                ax.add_patch(Circle(tuple(z), metric_radius, fill=False, ls="--", lw=0.7, color=col))
    if trail is not None:
        tr = _np(trail)
        if segments:
            for start, stop, name in segments:
                seg = tr[start : stop + 1]
                ax.plot(seg[:, 0], seg[:, 1], "-", lw=1.8, color=COLOR_HEX.get(name, name))
        else:
            ax.plot(tr[:, 0], tr[:, 1], "-", lw=1.5, color="#1f3b8f")
    if robot_pos is not None:
        p = _np(robot_pos).reshape(2)
        ax.add_patch(Circle(tuple(p), 0.1 * sc, color="#1f3b8f", zorder=5))
        if robot_heading is not None:
            th = float(_np(robot_heading))
            ax.annotate("", xy=(p[0] + 0.45 * sc * math.cos(th), p[1] + 0.45 * sc * math.sin(th)), xytext=tuple(p),
                        arrowprops=dict(arrowstyle="->", lw=1.8, color="#1f3b8f"), zorder=6)
    ax.set_xlim(-arena - 0.1 * sc, arena + 0.1 * sc)
    ax.set_ylim(-arena - 0.1 * sc, arena + 0.1 * sc)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=10)
    return fig


def draw_zone_layout(ax, zone_pos, *, names: Sequence[str], arena: float, zone_radius: float) -> None:
    """Draws a zones layout on ``ax``: the square walls of half-width ``arena`` and a disc of
    ``zone_radius`` per zone (``zone_pos [C, Z, 2]``, region-major in the order of ``names``)."""
    from matplotlib.patches import Circle, Rectangle

    ax.add_patch(Rectangle((-arena, -arena), 2 * arena, 2 * arena, fill=False, lw=2.5, color="#555555"))
    for ci, name in enumerate(names):
        for z in _np(zone_pos)[ci]:
            ax.add_patch(Circle(tuple(z), zone_radius, color=color_of(name, ci), alpha=0.85, ec="#333333", lw=0.6))
    pad = 0.1 * arena / 2.4
    ax.set_xlim(-arena - pad, arena + pad)
    ax.set_ylim(-arena - pad, arena + pad)


