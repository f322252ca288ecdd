"""ZoneEnv's own figures: skill values over the arena (:func:`value_grid`, the paper's Fig. 5
:func:`plot_value_maps`) and a scripted controller's trail over a random layout (:func:`zones_picture`).

These speak ZoneEnv's keys (robot and zone positions), so they live beside it; the pictures of
any env are :func:`torchrl_stl.viz.plot_episode`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from ..configs import comma_list, count, option
from ..viz import COLOR_HEX
from .zone_drawing import plot_zones
from .zones import ZONE_COLORS, ZoneEnv

__all__ = ["value_grid", "plot_value_maps", "ZonesPictureConfig", "zones_picture"]


def value_grid(skills, zone_pos, *, resolution: int = 60, heading: float = 0.0, env_kwargs: dict | None = None):
    """Skill values over an (x, y) grid at a fixed heading and layout.

    Returns ``(xs [R], ys [R], values [R, R, k])`` with ``values[i, j]`` at ``(xs[j], ys[i])``.
    """
    lim = 2.3
    xs = torch.linspace(-lim, lim, resolution)
    ys = torch.linspace(-lim, lim, resolution)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    pos = torch.stack([gx, gy], -1).reshape(-1, 2)
    n = pos.shape[0]
    env = ZoneEnv([n], goal=None, max_steps=None, seed=0, **(env_kwargs or skills.meta.get("env", {})))
    td = env.reset(TensorDict({"robot_pos": pos, "robot_heading": torch.full((n,), heading),
                               "zone_pos": torch.as_tensor(zone_pos).expand(n, *zone_pos.shape).clone()}, [n]),
                   set_state=True)
    with torch.no_grad():
        v = skills.values(td["observation"])
    return xs, ys, v.reshape(resolution, resolution, skills.k)


def plot_value_maps(skills, *, seed: int = 0, resolution: int = 60, out: str = "docs/results/skills/value_maps.png") -> Path:
    """The paper's Fig. 5: each skill's value over the arena at heading 0, for one random layout."""
    import matplotlib  # optional: only pictures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    env = ZoneEnv([], goal=None, seed=seed, **skills.meta.get("env", {}))
    zone_pos = env.reset()["zone_pos"]
    xs, ys, v = value_grid(skills, zone_pos, resolution=resolution)
    cols = 2 if skills.k == 4 else skills.k
    rows = -(-skills.k // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for i, name in enumerate(skills.names):
        ax = axes[i // cols][i % cols]
        im = ax.imshow(v[..., i].numpy(), origin="lower", extent=(-2.3, 2.3, -2.3, 2.3), vmin=0, vmax=1,
                       cmap="viridis")
        for ci, cname in enumerate(env.colors):
            for z in zone_pos[ci]:
                ax.add_patch(Circle(tuple(z.tolist()), 0.25, fill=ci == i, lw=1.5, alpha=0.9,
                                    ec=COLOR_HEX.get(cname, cname), fc=COLOR_HEX.get(cname, cname)))
        ax.set_title(f"V_{name}", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.046)
    for j in range(skills.k, rows * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle(f"Skill values at heading 0 (robot facing +x), layout seed {seed}", fontsize=11)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)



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

    goals: list[str] = option(default_factory=lambda: ["red", "yellow", "black"], parse=comma_list,
                              help="comma-separated colours to visit in order")
    steps_per_goal: int = option(100, parse=count(1, 1_000_000))
    until_reached: bool = option(False)
    seed: int = option(0)
    out: str = option("docs/results/case_studies/zones_scripted.png")


def zones_picture(cfg: ZonesPictureConfig) -> dict:
    """Draws the layout of ``cfg.seed`` and the controller's trail to ``cfg.out``.

    Returns:
        ``{"out": path, "visits": [{"goal", "reached_at_step"}], "steps": low-level steps}``.

    Raises:
        ValueError: an unknown colour in ``cfg.goals``.
    """
    from .zones_scripted import ScriptedZoneController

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
