"""The chance planner's screen: every sequence's sampled trajectories drawn one sequence at a time
against grown as a tree (sequences with a common beginning share its draws), on the shipped
ManiSkill dynamics and its held-out errors (4 options over 6 steps: 4,096 sequences, 32 samples
each), and a whole plan. Medians of ``--repeats`` runs in one process, one thread, the two screens
interleaved so that the machine's load moves both alike; the chances the two give are compared too
(their correlation over the 4,096 sequences and their means).

    python benchmarks/chance_planner.py --json docs/results/speed/bench_chance_planner.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.modules.planners import ChancePlanner, STLObjective, all_sequences
from torchrl_stl.recipes import load_dynamics

# the battery's response pattern, tightened for the sampling as evaluate plans it
FORMULA = "F[0,2] (i > 0.9) & G[0,2] (G[0,1] (i <= 0.9) | F[1,2] (j > 0.9))"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", help="write the medians here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    dyn = load_dynamics(env="maniskill")
    k = dyn.k
    obj = STLObjective(FORMULA, signals=("i", "j", "k", "l")[:k])
    goals = dyn.options.goals
    choices = torch.stack([(goals == g).nonzero()[0, 0] for g in range(k)])[None]  # each goal's first option
    planner = ChancePlanner(VFSWorldModelEnv(dyn), obj, horizon=6, choices=choices)
    z0 = torch.tensor([[0.30, 0.45, 0.35, 0.50]])[:, :k]
    seqs = all_sequences(k, 6).expand(1, -1, -1)
    load0 = os.getloadavg()[0]
    indep, tree, plans = [], [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        a = planner.chance(z0, seqs, None, planner.screen_samples)
        indep.append(time.perf_counter() - t)
        t = time.perf_counter()
        b = planner.screen(z0, 6, None, planner.screen_samples)
        tree.append(time.perf_counter() - t)
        plans.append(planner.plan(z0).time_s)
    corr = float(torch.corrcoef(torch.stack([a[0], b[0]]))[0, 1])
    row = {"sequences": int(seqs.shape[1]), "screen_samples": planner.screen_samples,
           "independent_s_median": statistics.median(indep), "tree_s_median": statistics.median(tree),
           "speedup": statistics.median(indep) / statistics.median(tree), "plan_s_median": statistics.median(plans),
           "chance_correlation": corr, "chance_mean_independent": float(a.mean()), "chance_mean_tree": float(b.mean()),
           "repeats": args.repeats, "load_average": [load0, os.getloadavg()[0]]}
    print(f"screen of {row['sequences']} sequences x {row['screen_samples']} samples: independent "
          f"{row['independent_s_median']:.2f} s, tree {row['tree_s_median']:.2f} s ({row['speedup']:.1f}x); "
          f"a whole plan {row['plan_s_median']:.2f} s; chances correlate {corr:.3f} (means "
          f"{row['chance_mean_independent']:.3f} / {row['chance_mean_tree']:.3f}); load {load0:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(row, indent=1) + "\n")


if __name__ == "__main__":
    main()
