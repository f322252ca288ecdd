"""``torchrl-stl demo``: the main job on the embedded defaults.

What exists so far: the STL engine. The demo parses the paper's case-study formulas, and for each
one scores 10,000 candidate VFS trajectories at once and keeps the best. The trajectories come
from a hand-written *toy* VFS model (the chosen skill's value rises toward 1, the others decay);
the learned VFS dynamics and the real skills replace it as the pipeline grows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DemoConfig", "run_demo", "toy_vfs_rollout", "CASE_STUDIES"]

ZONE_COLORS = ("black", "red", "white", "yellow")
CASE_STUDIES = {
    "phi_a": ("reach red within 2 steps and stay 5", "F[0,2] G[0,5] (red > 0.9)"),
    "phi_b": (
        "avoid yellow until red, then avoid white until black",
        "(yellow < 0.2) U[0,2] (red > 0.9 & ((white < 0.2) U[0,2] (black > 0.9)))",
    ),
    "phi_c": (
        "red, then black, then yellow",
        "F[0,3] (red > 0.9 & F[0,3] (black > 0.9 & F[0,4] (yellow > 0.9)))",
    ),
}


@dataclass
class DemoConfig:
    """Options of the demo.

    Attributes:
        candidates: skill sequences scored per formula.
        horizon: high-level steps per sequence (the paper: 24).
        seed: seed of the candidate sampler and the start VFS.
        out: folder for the figure and JSON.
        plot: write the figure.
        repeat: probability that a candidate keeps its previous skill (0: uniform sequences).
    """

    candidates: int = 10_000
    horizon: int = 24
    seed: int = 0
    out: str = "out/demo"
    plot: bool = True
    repeat: float = 0.7


def toy_vfs_rollout(z0, skills, *, rise: float = 0.7, decay: float = 0.5):
    """Toy VFS model: ``Z' = Z + rise (1 - Z)`` on the active skill's entry, ``Z' = decay Z`` on
    the others. ``z0 [N, k]``, ``skills [N, H]`` (long) -> ``[N, H + 1, k]``."""
    import torch

    k = z0.shape[-1]
    traj = [z0]
    z = z0
    for t in range(skills.shape[1]):
        hot = torch.nn.functional.one_hot(skills[:, t], k).to(z.dtype)
        z = hot * (z + rise * (1 - z)) + (1 - hot) * (decay * z)
        traj.append(z)
    return torch.stack(traj, 1)


def sticky_skill_sequences(n: int, horizon: int, k: int, repeat: float, generator):
    """``[n, horizon]`` skill indices; each step keeps the previous skill with prob ``repeat``."""
    import torch

    fresh = torch.randint(k, (n, horizon), generator=generator)
    keep = torch.rand(n, horizon, generator=generator) < repeat
    keep[:, 0] = False
    # index of the last fresh draw at or before each step
    idx = torch.arange(horizon).expand(n, horizon).masked_fill(keep, 0).cummax(1).values
    return fresh.gather(1, idx)


def run_demo(cfg: DemoConfig) -> dict:
    """Runs the demo; returns a JSON-able summary."""
    import torch

    from ..stl import parse

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(cfg.seed)
    z0 = 0.05 + 0.25 * torch.rand(1, len(ZONE_COLORS), generator=g)
    skills = sticky_skill_sequences(cfg.candidates, cfg.horizon, len(ZONE_COLORS), cfg.repeat, g)
    traj = toy_vfs_rollout(z0.expand(cfg.candidates, -1), skills)
    results = {}
    print(f"start VFS {dict(zip(ZONE_COLORS, [round(v, 3) for v in z0[0].tolist()]))}; "
          f"{cfg.candidates} random skill sequences of {cfg.horizon} steps "
          f"(repeat prob {cfg.repeat}; toy VFS model)\n")
    for name, (words, text) in CASE_STUDIES.items():
        phi = parse(text, signals=ZONE_COLORS)
        t0 = time.perf_counter()
        rho = phi.robustness(traj)
        dt = time.perf_counter() - t0
        best = int(rho.argmax())
        plan = [ZONE_COLORS[i] for i in skills[best, : int(min(phi.horizon, cfg.horizon))].tolist()]
        sat = float((rho > 0).float().mean())
        results[name] = {
            "formula": str(phi), "horizon": phi.horizon, "best_robustness": float(rho[best]),
            "satisfying_fraction": sat, "plan": plan, "score_ms": dt * 1e3,
            "trajectory": traj[best].tolist(), "candidates": cfg.candidates,
        }
        print(f"{name}: {words}\n  {phi}\n  horizon {phi.horizon}; scored {cfg.candidates} "
              f"trajectories in {dt * 1e3:.2f} ms; {100 * sat:.1f}% satisfy it")
        print(f"  best rho {float(rho[best]):+.3f} with plan {' -> '.join(plan)}\n")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.plot:
        path = out / "case_studies_toy_vfs.png"
        _plot(results, path)
        print(f"figure: {path}")
    import json

    (out / "demo.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"summary: {out / 'demo.json'}")
    return results


def _plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    colors = {"black": "#222222", "red": "#d62728", "white": "#9e9e9e", "yellow": "#e6b800"}
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.4), sharey=True)
    for ax, (name, r) in zip(np.atleast_1d(axes), results.items()):
        traj = np.asarray(r["trajectory"])
        H = min(int(r["horizon"]) + 1, traj.shape[0])
        for i, c in enumerate(ZONE_COLORS):
            ax.plot(range(H), traj[:H, i], "-o", ms=3, color=colors[c], label=c)
        ax.axhline(0.9, ls="--", lw=0.8, color="green")
        ax.axhline(0.2, ls=":", lw=0.8, color="purple")
        ax.set_title(f"{name}: rho = {r['best_robustness']:+.3f}", fontsize=10)
        ax.set_xlabel("high-level step")
    np.atleast_1d(axes)[0].set_ylabel("skill value V_i")
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="center right")
    fig.suptitle(f"Best of {r['candidates']} random skill sequences per formula (toy VFS model)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_demo_parser(sub) -> None:
    d = sub.add_parser("demo", help="run the main job on the embedded defaults")
    d.add_argument("--candidates", type=int, default=DemoConfig.candidates)
    d.add_argument("--horizon", type=int, default=DemoConfig.horizon)
    d.add_argument("--seed", type=int, default=DemoConfig.seed)
    d.add_argument("--repeat", type=float, default=DemoConfig.repeat,
                   help="probability a candidate keeps its previous skill (0: uniform)")
    d.add_argument("--out", default=DemoConfig.out, help="output folder (figure, JSON)")
    d.add_argument("--no-plot", action="store_true")

    def _run(args):
        run_demo(DemoConfig(candidates=args.candidates, horizon=args.horizon, seed=args.seed,
                            repeat=args.repeat, out=args.out, plot=not args.no_plot))
        return 0

    d.set_defaults(func=_run)
