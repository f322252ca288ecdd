"""Markdown tables of docs/results/*.json (written by benchmarks/run_experiments.sh and
benchmarks/run_maniskill.sh).

    python benchmarks/results_tables.py > /tmp/tables.md
    python benchmarks/results_tables.py maniskill [PREFIX]   # ManiSkill rows (PREFIX ms_ or ms_v1_)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

RES = Path(__file__).resolve().parents[1] / "docs" / "results"
PAPER = {  # Table II of the paper: SR / NoC
    ("rs", "phi1"): (0.85, 70.96), ("rs", "phi2"): (0.69, 85.39), ("rs", "phi3"): (0.47, None),
    ("vfs", "phi1"): (0.80, 127.74), ("vfs", "phi2"): (0.63, 158.89), ("vfs", "phi3"): (0.42, None),
}
PAPER_T1 = {(0.7, 0.3): (0.8, 193.3), (0.7, 0.2): (0.8, 55.9), (0.7, 0.1): (0.7, 28.0), (0.8, 0.3): (0.9, 128.2),
            (0.8, 0.2): (0.8, 94.2), (0.8, 0.1): (0.7, 54.3), (0.9, 0.3): (0.9, 120.8), (0.9, 0.2): (0.9, 53.4),
            (0.9, 0.1): (0.8, 19.5)}


def load(name):
    p = RES / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def fmt_ci(lo, hi, digits=2):
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def row(label, d, paper=None):
    if d is None:
        return f"| {label} | (not run) | | | | | | |"
    p = "" if paper is None else f"{paper[0]:.2f} / {'-' if paper[1] is None else f'{paper[1]:.1f}'}"
    return (f"| {label} | {d['success_rate']:.2f} {fmt_ci(*d['success_rate_ci95'])} | {d['strict_success_rate']:.2f} | "
            f"{d['noc_mean']:.1f} {fmt_ci(*d['noc_ci95'], digits=1)} | {d['realised_robustness_mean']:+.3f} | "
            f"{d['realised_satisfaction_rate']:.2f} | "
            f"{d['planning_time_s_per_episode']:.2f} | {p} |")


PAPER_MS = {"phi1": 0.65, "phi2": 0.33, "phi3": 0.18}  # Section IV.B: SR of STLSP on ManiSkill


def maniskill(prefix: str = "ms_") -> int:
    head = ("| run | SR [95% CI] | strict SR | NoC [95% CI] | realised rho | STL satisfied (real VFS) | "
            "plan s / episode | paper SR |\n|---|---|---:|---|---:|---:|---:|---|")
    print(head)
    for t in ("phi1", "phi2", "phi3"):
        for name, label in (("stlsp_rs", "rs, open, 10k (paper setting)"), ("cem_closed", "cem, closed, 4k/plan"),
                            ("exhaustive_closed", "exhaustive, closed"), ("stlsp_rs", "rs, open, eps_avoid 0.2")):
            suffix = "_ea0.2" if "0.2" in label else ""
            if suffix and t == "phi3":
                continue
            print(row(f"{t} {label}", load(f"{prefix}{name}_{t}{suffix}"), (PAPER_MS[t], None)))
    return 0


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "maniskill":
        return maniskill(*sys.argv[2:3])
    head = ("| run | SR [95% CI] | strict SR | NoC [95% CI] | realised rho | STL satisfied (real VFS) | "
            "plan s / episode | paper SR / NoC |\n|---|---|---:|---|---:|---:|---:|---|")
    print("### Table II (2 x 1024 dynamics, open loop, 10,000 candidates, 100 episodes per row)\n")
    print(head)
    for t in ("phi1", "phi2", "phi3"):
        print(row(f"STLSP (rs) {t}", load(f"t2_stlsp_rs_{t}"), PAPER[("rs", t)]))
        print(row(f"VFS baseline {t}", load(f"t2_vfs_{t}"), PAPER[("vfs", t)]))
    print("\n### Beyond the paper (2 x 256 dynamics, 100 episodes per row)\n")
    print(head)
    for t in ("phi1", "phi2", "phi3"):
        for name, label in (("small_rs", "rs, open, 10k"), ("small_cem", "cem, open, 10k"),
                            ("small_mppi", "mppi, open, 10k"), ("small_cem_closed", "cem, closed, 4k/plan")):
            print(row(f"{t} {label}", load(f"{name}_{t}"), PAPER[("rs", t)]))
    print("\n### Table I (phi1, random shooting 10k, 2 x 256 dynamics, 100 episodes per cell)\n")
    print("| eps_reach | eps_avoid | SR | strict SR | NoC | paper SR / NoC (10 episodes) |\n|---:|---:|---:|---:|---:|---|")
    for er in (0.7, 0.8, 0.9):
        for ea in (0.3, 0.2, 0.1):
            d = load(f"t1_rs_er{er}_ea{ea}")
            ps, pn = PAPER_T1[(er, ea)]
            if d is None:
                print(f"| {er} | {ea} | (not run) | | | {ps} / {pn} |")
            else:
                print(f"| {er} | {ea} | {d['success_rate']:.2f} | {d['strict_success_rate']:.2f} | {d['noc_mean']:.1f} | "
                      f"{ps} / {pn} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
