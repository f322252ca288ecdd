"""``torchrl-stl zones-picture``: a random ZoneEnv layout and the trail of a controller visiting
goal colours in sequence (each for a fixed number of steps, or until reached)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..envs import ZONE_COLORS, ZoneEnv
from ..modules import ScriptedZoneController
from ..viz import plot_zones

__all__ = ["ZonesPictureConfig", "zones_picture"]


@dataclass
class ZonesPictureConfig:
    """Options.

    Attributes:
        goals: colours to visit in order.
        steps_per_goal: low-level steps per goal (the paper's tau = 100).
        until_reached: switch to the next goal as soon as the current one is reached.
        seed: layout seed.
        out: PNG path.
    """

    goals: list[str] = field(default_factory=lambda: ["red", "yellow", "black"])
    steps_per_goal: int = 100
    until_reached: bool = False
    seed: int = 0
    out: str = "docs/zones_scripted.png"


def zones_picture(cfg: ZonesPictureConfig) -> dict:
    """Draws the layout of ``cfg.seed`` and the controller's trail to ``cfg.out``.

    Returns:
        ``{"out": path, "visits": [{"goal", "reached_at_step"}], "steps": low-level steps}``.

    Raises:
        ValueError: an unknown colour in ``cfg.goals``.
    """
    env = ZoneEnv([], goal=None, max_steps=None, seed=cfg.seed)
    bad = [g for g in cfg.goals if g not in env.colors]
    if bad:
        raise ValueError(f"unknown colours {bad}; known: {', '.join(env.colors)}")
    td = env.reset()
    start = td.clone()
    trail, segments, visited = [td["robot_pos"].clone()], [], []
    for goal in cfg.goals:
        ctrl = ScriptedZoneController(color=env.colors.index(goal))
        seg_start = len(trail) - 1
        reached_at = None
        for t in range(cfg.steps_per_goal):
            ctrl(td)
            td = env.step(td)["next"]
            trail.append(td["robot_pos"].clone())
            if reached_at is None and bool(td["inside"][env.colors.index(goal)]):
                reached_at = t + 1
                if cfg.until_reached:
                    break
        segments.append((seg_start, len(trail) - 1, goal))
        visited.append({"goal": goal, "reached_at_step": reached_at})
    trail_t = torch.stack(trail)
    title = "scripted controller: " + " -> ".join(cfg.goals)
    fig = plot_zones(start["zone_pos"], start["robot_pos"], start["robot_heading"], colors=ZONE_COLORS,
                     trail=trail_t, segments=segments, title=title)
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(cfg.out, dpi=120, bbox_inches="tight")
    import matplotlib.pyplot as plt  # optional: only pictures need it

    plt.close(fig)
    return {"out": cfg.out, "visits": visited, "steps": len(trail) - 1}
