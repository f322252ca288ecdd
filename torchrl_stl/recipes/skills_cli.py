"""CLI commands around the skills: ``evaluate-skills`` and ``plot-values``."""

from __future__ import annotations

from pathlib import Path

from .loading import load_skills

__all__ = ["add_parsers", "load_skills", "value_grid", "plot_value_maps"]


def value_grid(skills, zone_pos, *, resolution: int = 60, heading: float = 0.0, env_kwargs: dict | None = None):
    """Skill values over an (x, y) grid at a fixed heading and layout.

    Returns ``(xs [R], ys [R], values [R, R, k])`` with ``values[i, j]`` at ``(xs[j], ys[i])``.
    """
    import torch
    from tensordict import TensorDict

    from ..envs import ZoneEnv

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


def plot_value_maps(skills, *, seed: int = 0, resolution: int = 60, out: str = "docs/value_maps.png") -> Path:
    """The paper's Fig. 5: each skill's value over the arena at heading 0, for one random layout."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from ..envs import ZoneEnv
    from ..viz import COLOR_HEX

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


def add_parsers(sub) -> None:
    from .cli import add_env_argument

    e = sub.add_parser("evaluate-skills", help="success rate and steps to reach of each skill")
    e.add_argument("--skills", help="skill folder (default: the shipped asset of --env)")
    add_env_argument(e, "whose shipped skills")
    e.add_argument("--episodes", type=int, default=1000)
    e.add_argument("--max-steps", type=int, help="low-level steps per episode (default: the env's, zones 500, "
                                                  "maniskill 50 = one skill execution)")
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--avoid-prob", type=float,
                   help="reach-avoid skills: each other colour is avoided with this probability per episode, and "
                        "entering one fails it (default: 0.5 for reach-avoid skills, 0 otherwise)")
    e.add_argument("--paper", action="store_true", help="the paper's reach skills (ZoneEnv)")
    e.add_argument("--json", help="write the result as JSON")
    e.add_argument("--update-manifest", action="store_true",
                   help="record the result under 'evaluation' in the skill folder's manifest.json")

    def _eval(args):
        import time

        import torch

        from .cli import _write_json
        from .evaluate_skills import evaluate_skills

        torch.set_num_threads(1)
        from .loading import resolve

        from .cli import UserError

        lib = load_skills(args.skills, env=args.env, paper=args.paper)
        max_steps = resolve(args.max_steps, lib, "skill_max_steps")
        avoid_prob = args.avoid_prob if args.avoid_prob is not None else (
            0.5 if getattr(lib, "avoid_conditioned", False) else 0.0)
        if not 0.0 <= avoid_prob <= 1.0:
            raise UserError(f"--avoid-prob must be in [0, 1], got {avoid_prob}")
        t0 = time.perf_counter()
        res = evaluate_skills(lib, episodes=args.episodes, max_steps=max_steps, seed=args.seed, avoid_prob=avoid_prob)
        res["eval_wall_s"] = time.perf_counter() - t0
        print(f"{'skill':>8} {'success':>8} {'95% CI':>15} {'mean steps':>11} {'entered avoid':>14}   "
              f"({args.episodes} episodes, <= {max_steps} steps, avoid probability {avoid_prob})")
        for name, r in res["skills"].items():
            ms = f"{r['mean_steps']:.1f}" if r["mean_steps"] is not None else "-"
            print(f"{name:>8} {r['success_rate']:8.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] {ms:>11} "
                  f"{r['violation_rate']:14.3f}")
        _write_json(args.json, res)
        if args.update_manifest:
            from .cli import record_evaluation

            record_evaluation(lib.manifest_path, res)
        return 0

    e.set_defaults(func=_eval)

    p = sub.add_parser("plot-values", help="heatmaps of each skill's value over the arena (paper Fig. 5)")
    p.add_argument("--skills", help="skill folder (default: the shipped asset)")
    p.add_argument("--seed", type=int, default=0, help="layout seed")
    p.add_argument("--resolution", type=int, default=60)
    p.add_argument("--out", default="docs/value_maps.png")

    def _plot(args):
        out = plot_value_maps(load_skills(args.skills), seed=args.seed, resolution=args.resolution, out=args.out)
        print(f"picture: {out}")
        return 0

    p.set_defaults(func=_plot)
