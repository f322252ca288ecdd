"""The same commands on two checkouts of the repository, compared number for number.

A refactor must not change a result: this runs a few evaluate / plan commands (ZoneEnv phi1-3, a
ManiSkill row, a receding-horizon plan) with fixed seeds on the checkout ``--before`` (a folder
holding an older commit, e.g. ``git worktree add --detach ../before <commit>``) and on this one,
and compares their JSON results field by field (times, the command line and the sources of the
settings aside). Writes one JSON summary; exit 1 where a number differs.

    python experiments/identity_check.py --before ../before --json docs/results/history/refactor_identity.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
COMMANDS = {
    "zones_phi1": ["evaluate", "--task", "phi1", "--episodes", "20", "--seed", "3"],
    "zones_phi2": ["evaluate", "--task", "phi2", "--episodes", "20", "--seed", "3"],
    "zones_phi3": ["evaluate", "--task", "phi3", "--episodes", "20", "--seed", "3"],
    "maniskill_phi2": ["evaluate", "--env", "maniskill", "--task", "phi2", "--episodes", "6", "--seed", "3"],
    "plan_receding": ["plan", "F[0,8] (red > 0.9) & F[10,18] (black > 0.9) & F[20,28] (white > 0.9)", "--seed", "5"],
}
IGNORED = {"sources", "command", "git_commit", "package_version", "rendered"}  # and every key naming a time


def differences(a, b, path: str = "") -> list[str]:
    """Where two JSON values differ (keys naming a time, and :data:`IGNORED`, aside)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k in IGNORED or "time" in k or k.startswith("wall"):
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only on one side")
            else:
                out += differences(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        out = [f"{path}: {len(a)} vs {len(b)} items"] if len(a) != len(b) else []
        for i, (x, y) in enumerate(zip(a, b)):
            out += differences(x, y, f"{path}[{i}]")
        return out
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def run(checkout: Path, argv: list[str], out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "torchrl_stl", *argv, "--json", str(out)], cwd=checkout, env=env,
                   check=True, capture_output=True, text=True)
    return json.loads(out.read_text())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", type=Path, required=True, help="a checkout of the older commit")
    p.add_argument("--json", type=Path, help="write the summary here")
    args = p.parse_args()
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=args.before, capture_output=True, text=True).stdout.strip()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, argv in COMMANDS.items():
            a = run(args.before.resolve(), argv, Path(tmp) / f"a_{name}.json")
            b = run(HERE, argv, Path(tmp) / f"b_{name}.json")
            diff = differences(a, b)
            rows[name] = {"command": "torchrl-stl " + " ".join(argv), "identical": not diff, "differences": diff[:20],
                          **{k: b[k] for k in ("task_success_rate", "success_rate", "noc_mean", "verdict_agreement",
                                               "predicted_robustness_mean", "predicted_robustness",
                                               "physical_robustness", "task_success") if k in b}}
            print(f"{name}: {'identical' if not diff else f'{len(diff)} differences, e.g. {diff[0]}'}")
    summary = {"before": commit, "rows": rows, "identical": all(r["identical"] for r in rows.values())}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if summary["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
