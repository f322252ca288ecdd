"""``torchrl-stl zones-picture``: a random ZoneEnv layout and the trail of a controller visiting
goal colours in sequence (each for a fixed number of steps, or until reached)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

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
    import torch

    from ..envs import ZONE_COLORS, ZoneEnv
    from ..modules import ScriptedZoneController
    from ..viz import plot_zones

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
    import matplotlib.pyplot as plt

    plt.close(fig)
    return {"out": cfg.out, "visits": visited, "steps": len(trail) - 1}


def add_parser(sub) -> None:
    p = sub.add_parser("zones-picture", help="draw a random layout and a scripted controller's trail")
    p.add_argument("--goals", default="red,yellow,black", help="comma-separated colours to visit in order")
    p.add_argument("--steps-per-goal", type=int, default=100)
    p.add_argument("--until-reached", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=ZonesPictureConfig.out)

    def _run(args):
        from .cli import UserError

        try:
            res = zones_picture(ZonesPictureConfig(goals=args.goals.split(","), steps_per_goal=args.steps_per_goal,
                                                   until_reached=args.until_reached, seed=args.seed, out=args.out))
        except ValueError as e:
            raise UserError(str(e)) from None
        for v in res["visits"]:
            at = v["reached_at_step"]
            print(f"{v['goal']:>7}: {'reached after ' + str(at) + ' steps' if at else 'not reached'}")
        print(f"picture: {res['out']}")
        return 0

    p.set_defaults(func=_run)
