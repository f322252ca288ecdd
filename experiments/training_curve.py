"""The learning curve of a ``train-skills`` run: evaluation success (worst skill and each skill)
and training success against environment steps and wall time, from the run's CSV logs.

    python experiments/training_curve.py runs/reach_avoid --csv docs/results/skills/reach_avoid_training.csv \
        --plot docs/results/skills/reach_avoid_training.png
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def read_scalars(run: Path) -> dict[str, dict[int, float]]:
    """``{name: {frames: value}}`` from ``run/logs/skills/scalars/*.csv`` (TorchRL's CSV logger)."""
    folder = run / "logs" / "skills" / "scalars"
    if not folder.is_dir():
        raise SystemExit(f"no CSV logs in {folder}")
    out = {}
    for f in sorted(folder.glob("*.csv")):
        rows = {}
        for line in f.read_text().splitlines():
            step, value = line.split(",")[:2]
            rows[int(float(step))] = float(value)  # a resumed run rewrites the replayed steps: keep the last
        out[f.stem] = rows
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="train-skills run folder")
    ap.add_argument("--csv", type=Path, help="write frames, wall_s, eval and train success here")
    ap.add_argument("--plot", type=Path, help="write the curve here (PNG)")
    args = ap.parse_args(argv)
    sc = read_scalars(args.run)
    evals = sorted(sc.get("eval_success_min", {}))
    cols = ["eval_success_min"] + sorted(k for k in sc if k.startswith("eval_success_") and k != "eval_success_min")
    wall = sc.get("wall_s", {})
    table = [[f, wall.get(f, float("nan"))] + [sc[c].get(f, float("nan")) for c in cols] for f in evals]
    print(f"{'frames':>10} {'wall min':>9} " + " ".join(f"{c[13:]:>8}" for c in cols))
    for row in table:
        print(f"{row[0]:>10} {row[1] / 60:9.1f} " + " ".join(f"{v:8.3f}" for v in row[2:]))
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with args.csv.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["frames", "wall_s", *cols])
            w.writerows(table)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        train = sc.get("train_success", {})
        fig, ax = plt.subplots(figsize=(6, 3.4))
        xs = [f / 1e6 for f in evals]
        ax.plot(xs, [sc["eval_success_min"][f] for f in evals], "-o", ms=3, color="k", label="eval, worst skill")
        for c in cols[1:]:
            ax.plot(xs, [sc[c][f] for f in evals], lw=0.8, alpha=0.7, label=f"eval, {c[13:]}")
        tf = sorted(train)
        ax.plot([f / 1e6 for f in tf], [train[f] for f in tf], lw=0.6, color="grey", alpha=0.6, label="train episodes")
        ax.set_xlabel("environment steps (millions)")
        ax.set_ylabel("success (reached, no avoid zone entered)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=120)
        plt.close(fig)
        print(f"picture {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
