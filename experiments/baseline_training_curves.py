"""The learned baselines' in-distribution success against training frames, one curve per run.

Each run's ``history.csv`` (written by ``train-deepltl`` / ``train-ltl2action``: a row per update,
every tenth with ``eval_success``, the success on fresh tasks of its own training distribution)
gives one curve; the picture has a marker per evaluation.

    python experiments/baseline_training_curves.py \
        --run "DeepLTL (default ZoneEnv)=docs/results/baselines/deepltl/history.csv" \
        --run "DeepLTL (its own zones)=docs/results/baselines/deepltl/faithful_history.csv" \
        --run "LTL2Action (shipped)=checkpoints/ltl2action_entropy0005/history.csv" \
        --out docs/results/baselines/training_curves.png
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def evaluations(path: Path) -> tuple[list[float], list[float]]:
    """``(frames in millions, eval_success)`` of the rows of a history that carry an evaluation."""
    frames, success = [], []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            if row.get("eval_success"):
                frames.append(float(row["frames"]) / 1e6)
                success.append(float(row["eval_success"]))
    return frames, success


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, help="LABEL=PATH of a history.csv (repeat)")
    p.add_argument("--out", required=True, help="the picture (.png, .pdf, .svg)")
    args = p.parse_args(argv)
    runs = []
    for item in args.run:
        label, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            print(f"baseline_training_curves: --run {item!r}: give LABEL=PATH of an existing history.csv",
                  file=sys.stderr)
            return 2
        runs.append((label, *evaluations(Path(path))))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for label, x, y in runs:
        ax.plot(x, y, marker="o", markersize=3, label=label)
    ax.set_xlabel("training frames (millions)")
    ax.set_ylabel("in-distribution success")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
