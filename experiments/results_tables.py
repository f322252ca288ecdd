"""Markdown tables of docs/results/<topic>/*.json (written by experiments/paper_tables.sh and
experiments/maniskill_tables.sh); tools/results.py puts them into docs/RESULTS.md.

    python experiments/results_tables.py > /tmp/tables.md
    python experiments/results_tables.py table2      # one of them: table2, beyond or table1
    python experiments/results_tables.py maniskill [PREFIX]   # ManiSkill rows (PREFIX ms_ or ms_v1_)
    python experiments/results_tables.py --trajectories /tmp/gt_runs --radius 0.5   # + task success re-scored
    python experiments/results_tables.py gt /tmp/gt_runs/*.pt --radius 0.25 0.5     # task success per file
    python experiments/results_tables.py robot --trajectories runs/trajectories     # the ground-truth table
    python experiments/results_tables.py pixels      # ManiSkill from pixels beside the state-based rows

"task success" is the ground truth of `evaluate` (the formula on the physical trace, at the run's
radius), "agreement" the fraction of episodes whose predicted verdict (plan robustness > 0) equals
it; "-" where a results JSON predates them. With `--trajectories DIR` the task success gets one
column per `--radius`: each row's `DIR/<name>.pt` (`evaluate --trajectories`) re-scored.
"""

from __future__ import annotations

import argparse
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
    """The results JSON ``docs/results/<topic>/<name>.json`` (whichever topic holds it), or None."""
    paths = sorted(RES.glob(f"*/{name}.json"))
    return json.loads(paths[0].read_text()) if paths else None


def fmt_ci(lo, hi, digits=2):
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


TRAJ_DIR: Path | None = None  # --trajectories
RADII: tuple[float, ...] = ()  # --radius, with --trajectories


def opt(d, key, fmt="{:.2f}"):
    """``d[key]`` formatted, or "-" where the JSON lacks it."""
    return "-" if d is None or d.get(key) is None else fmt.format(d[key])


def rescored(name, d, radius):
    """Task success at ``radius``: ``TRAJ_DIR/<name>.pt`` re-scored, else the JSON's own value
    where it was measured at that radius, else "-"."""
    p = None if TRAJ_DIR is None else TRAJ_DIR / f"{name}.pt"
    if p is not None and p.exists():
        from torchrl_stl.recipes.evaluation import load_trajectories, trajectories_task_success

        return f"{trajectories_task_success(load_trajectories(p), radius=radius)['task_success_rate']:.2f}"
    if d.get("task_success_radius") is not None and abs(d["task_success_radius"] - radius) < 1e-12:
        return opt(d, "task_success_rate")
    return "-"


def gt_head():
    """The ground-truth columns: one "task success" (at the run's radius), or one per ``--radius``."""
    names = [f"task success r={r:g}" for r in RADII] or ["task success"]
    return "".join(f"{c} | " for c in names) + "agreement | ", "---:|" * (1 + max(1, len(RADII)))


def head(last="paper SR / NoC"):
    cols, align = gt_head()
    return (f"| run | SR [95% CI] | strict SR | NoC [95% CI] | realised rho | STL satisfied (real VFS) | {cols}"
            f"plan s / episode | {last} |\n|---|---|---:|---|---:|---:|{align}---:|---|")


def row(label, d, paper=None, name=None):
    if d is None:
        return f"| {label} | (not run) |" + " |" * (8 + max(1, len(RADII)))
    p = "" if paper is None else f"{paper[0]:.2f} / {'-' if paper[1] is None else f'{paper[1]:.1f}'}"
    gt = "".join(f"{rescored(name, d, r)} | " for r in RADII) if RADII else f"{opt(d, 'task_success_rate')} | "
    return (f"| {label} | {d['success_rate']:.2f} {fmt_ci(*d['success_rate_ci95'])} | {d['strict_success_rate']:.2f} | "
            f"{d['noc_mean']:.1f} {fmt_ci(*d['noc_ci95'], digits=1)} | {d['realised_robustness_mean']:+.3f} | "
            f"{d['realised_satisfaction_rate']:.2f} | {gt}{opt(d, 'verdict_agreement')} | "
            f"{d['planning_time_s_per_episode']:.2f} | {p} |")


def named_row(label, name, paper=None):
    return row(label, load(name), paper, name)


PAPER_MS = {"phi1": 0.65, "phi2": 0.33, "phi3": 0.18}  # Section IV.B: SR of STLSP on ManiSkill


def maniskill(prefix: str = "ms_") -> int:
    print(head("paper SR"))
    for t in ("phi1", "phi2", "phi3"):
        for name, label in (("stlsp_rs", "rs, open, 10k (paper setting)"), ("cem_closed", "cem, closed, 4k/plan"),
                            ("exhaustive_closed", "exhaustive, closed"), ("stlsp_rs", "rs, open, eps_avoid 0.2")):
            suffix = "_ea0.2" if "0.2" in label else ""
            if suffix and t == "phi3":
                continue
            print(named_row(f"{t} {label}", f"{prefix}{name}_{t}{suffix}", (PAPER_MS[t], None)))
    return 0


ROBOT_ROWS = (  # (file prefix, label): the "robot does what the formula says" table
    ("gt_default_shield05", "**default**: reach-avoid options, formula's avoid sets, shield 0.5, cem 4k, open"),
    ("gt_grad", "default with the gradient planner (--planner grad: 100 restarts x 10 Adam steps)"),
    ("gt_default", "default without the shield"),
    ("gt_default_closed", "default without the shield, closed loop"),
    ("gt_search", "default without the shield, the planner picks avoid sets"),
    ("gt_nosticky", "default without the shield, uniform CEM candidates, no tie-break"),
    ("gt_reach_only", "reach-avoid skills, no avoid sets, no shield"),
    ("gt_shield05", "paper's skills + formula's avoid sets by shield 0.5 (rs 10k, 2x256, eps 0.2)"),
    ("gt_shield", "paper's skills + shield 0.85, GCRL-LTL's number (rs 10k, 2x1024, eps 0.2)"),
    ("gt_paper", "paper setting, 2x256 model"),
    ("t2_stlsp_rs", "paper setting, 2x1024 model (Table II)"),
)


def pixels() -> int:
    """Table II on ManiSkill from pixels beside the state-based default (``ms_descent_<task>[_s1]``):
    one camera (``ms_pixels_<task>[_s1]``), two cameras continued from it (``ms_pixels_2cam_<task>[_s1]``)
    and the shipped two cameras distilled from scratch (``ms_pixels_2cam_scratch_<task>[_s1]``); the same
    evaluation command, ``--obs pixels`` or not."""
    print("| task | seed | observation | task success [95% CI] | SR [95% CI] | strict SR | NoC | agreement | "
          "confusion sat-succ / sat-fail / viol-succ / viol-fail | plan s / episode | paper SR |")
    print("|---|---:|---|---|---|---:|---:|---:|---|---:|---:|")
    for t in ("phi1", "phi2", "phi3"):
        for seed, suffix in ((0, ""), (1, "_s1")):
            for obs, name in (("state features", f"ms_descent_{t}{suffix}"),
                              ("pixels, one camera", f"ms_pixels_{t}{suffix}"),
                              ("pixels, two cameras, continued", f"ms_pixels_2cam_{t}{suffix}"),
                              ("**pixels, two cameras from scratch (shipped)**",
                               f"ms_pixels_2cam_scratch_{t}{suffix}")):
                d = load(name)
                if d is None:
                    continue
                print(f"| {t} | {seed} | {obs} | {d['task_success_rate']:.2f} {fmt_ci(*d['task_success_rate_ci95'])} | "
                      f"{d['success_rate']:.2f} {fmt_ci(*d['success_rate_ci95'])} | {d['strict_success_rate']:.2f} | "
                      f"{d['noc_mean']:.2f} | {opt(d, 'verdict_agreement')} | {confusion(d)} | "
                      f"{d['planning_time_s_per_episode']:.2f} | {PAPER_MS[t]:.2f} |")
    return 0


def confusion(d):
    c = d.get("verdict_confusion")
    if not c:
        return "-"
    return (f"{c['satisfied_success']} / {c['satisfied_failure']} / {c['violated_success']} / "
            f"{c['violated_failure']}")


def robot(traj_dir: Path | None) -> int:
    """The ground-truth table: task success (r = 0.25, and 0.5 re-scored from the trajectories),
    strict SR, NoC, the verdict's agreement and confusion matrix, planning time."""
    print("| task | run | task success r=0.25 [95% CI] | r=0.5 | strict SR | NoC | agreement | "
          "confusion sat-succ / sat-fail / viol-succ / viol-fail | plan s / episode |")
    print("|---|---|---|---:|---:|---:|---:|---|---:|")
    for t in ("phi1", "phi2", "phi3"):
        for prefix, label in ROBOT_ROWS:
            name = f"{prefix}_{t}"
            d = load(name)
            if d is None and t == "phi3" and prefix in ("gt_nosticky", "gt_shield05"):
                continue  # phi3 has no avoid set: nothing to shield (not run)
            if d is None:
                print(f"| {t} | {label} | (not run) | | | | | | |")
                continue
            half = "-"
            p = None if traj_dir is None else traj_dir / f"{name}.pt"
            if p is not None and p.exists():
                from torchrl_stl.recipes.evaluation import load_trajectories, trajectories_task_success

                half = f"{trajectories_task_success(load_trajectories(p), radius=0.5)['task_success_rate']:.2f}"
            ts = opt(d, "task_success_rate")
            ci = fmt_ci(*d["task_success_rate_ci95"]) if d.get("task_success_rate_ci95") else ""
            print(f"| {t} | {label} | {ts} {ci} | {half} | {d['strict_success_rate']:.2f} | {d['noc_mean']:.1f} | "
                  f"{opt(d, 'verdict_agreement')} | {confusion(d)} | {d['planning_time_s_per_episode']:.2f} |")
    return 0


def ground_truth(paths, radii) -> int:
    """Task success of ``evaluate --trajectories`` files at each radius (a Markdown table)."""
    from torchrl_stl.recipes.evaluation import load_trajectories, trajectories_task_success

    print("| file | task | episodes | " + " | ".join(f"task success r={r:g}" for r in radii) + " |")
    print("|---|---|---:|" + "---:|" * len(radii))
    for p in paths:
        data = load_trajectories(p)
        rates = [trajectories_task_success(data, radius=r)["task_success_rate"] for r in radii]
        print(f"| {Path(p).name} | {data['task']} | {data['robot_pos'].shape[0]} | "
              + " | ".join(f"{x:.2f}" for x in rates) + " |")
    return 0


def table2() -> int:
    """Table II: STLSP (rs) and the VFS baseline, 2 x 1024 dynamics (``t2_stlsp_rs_<task>``, ``t2_vfs_<task>``)."""
    print(head())
    for t in ("phi1", "phi2", "phi3"):
        print(named_row(f"STLSP (rs) {t}", f"t2_stlsp_rs_{t}", PAPER[("rs", t)]))
        print(named_row(f"VFS baseline {t}", f"t2_vfs_{t}", PAPER[("vfs", t)]))
    return 0


def beyond() -> int:
    """CEM / MPPI / closed loop with the 2 x 256 dynamics (``small_<planner>_<task>``)."""
    print(head())
    for t in ("phi1", "phi2", "phi3"):
        for name, label in (("small_rs", "rs, open, 10k"), ("small_cem", "cem, open, 10k"),
                            ("small_mppi", "mppi, open, 10k"), ("small_cem_closed", "cem, closed, 4k/plan")):
            print(named_row(f"{t} {label}", f"{name}_{t}", PAPER[("rs", t)]))
    return 0


def table1() -> int:
    """Table I: the eps_reach x eps_avoid sweep on phi1 (``t1_rs_er<r>_ea<a>``)."""
    print("| eps_reach | eps_avoid | SR | strict SR | NoC | task success | agreement | paper SR / NoC (10 episodes) |\n"
          "|---:|---:|---:|---:|---:|---:|---:|---|")
    for er in (0.7, 0.8, 0.9):
        for ea in (0.3, 0.2, 0.1):
            d = load(f"t1_rs_er{er}_ea{ea}")
            ps, pn = PAPER_T1[(er, ea)]
            if d is None:
                print(f"| {er} | {ea} | (not run) | | | | | {ps} / {pn} |")
            else:
                print(f"| {er} | {ea} | {d['success_rate']:.2f} | {d['strict_success_rate']:.2f} | {d['noc_mean']:.1f} | "
                      f"{opt(d, 'task_success_rate')} | {opt(d, 'verdict_agreement')} | {ps} / {pn} |")
    return 0


PAPER_TABLES = {"table2": table2, "beyond": beyond, "table1": table1}


def main(argv=None) -> int:
    global TRAJ_DIR, RADII
    ap = argparse.ArgumentParser(description="Markdown tables of docs/results/<topic>/*.json")
    ap.add_argument("mode", nargs="?", default="paper",
                    help="paper (default: table2, beyond, table1) | table2 | beyond | table1 | maniskill [PREFIX] | "
                         "gt FILE... | robot | pixels")
    ap.add_argument("args", nargs="*", help="maniskill: the file prefix (ms_); gt: trajectories files")
    ap.add_argument("--trajectories", metavar="DIR", help="re-score DIR/<name>.pt at each --radius (extra columns)")
    ap.add_argument("--radius", type=float, nargs="+", help="radii for --trajectories (default 0.5) or gt (0.25 0.5)")
    a = ap.parse_args(argv)
    if a.mode == "gt":
        return ground_truth(a.args, a.radius or [0.25, 0.5])
    if a.trajectories:
        TRAJ_DIR, RADII = Path(a.trajectories), tuple(a.radius or [0.5])
    if a.mode == "maniskill":
        return maniskill(*a.args[:1])
    if a.mode == "pixels":
        return pixels()
    if a.mode == "robot":
        return robot(Path(a.trajectories) if a.trajectories else None)
    if a.mode in PAPER_TABLES:
        return PAPER_TABLES[a.mode]()
    print("### Table II (2 x 1024 dynamics, open loop, 10,000 candidates, 100 episodes per row)\n")
    table2()
    print("\n### Beyond the paper (2 x 256 dynamics, 100 episodes per row)\n")
    beyond()
    print("\n### Table I (phi1, random shooting 10k, 2 x 256 dynamics, 100 episodes per cell)\n")
    table1()
    return 0


if __name__ == "__main__":
    sys.exit(main())
