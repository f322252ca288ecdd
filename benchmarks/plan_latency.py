"""Wall time of the command line as a user runs it (issue 13's speed targets), start-up included.

Runs each command ``--repeats`` times in a fresh process (``OMP_NUM_THREADS=1``) and prints the
median and every run, plus the machine's load average before and after, since a shared machine's
load moves these numbers by seconds:

    python benchmarks/plan_latency.py                 # --help, plan with its defaults, 5 runs each
    python benchmarks/plan_latency.py --evaluate      # + the README's evaluate example (100 episodes), once
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "torchrl_stl"]
PLAN = ["plan", "F[0,10] (red > 0.9) & G[0,24] (white < 0.9)"]


def wall(cmd: list[str]) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--evaluate", action="store_true", help="also time the README's evaluate example once")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    rows = [("torchrl-stl --help", CLI + ["--help"]), ("torchrl-stl " + " ".join(PLAN[:1]) + ' "..." (defaults)',
                                                         CLI + PLAN)]
    for name, cmd in rows:
        runs = [wall(cmd) for _ in range(args.repeats)]
        print(f"{name}: median {statistics.median(runs):.2f} s  runs " + " ".join(f"{r:.2f}" for r in runs))
    if args.evaluate:
        with tempfile.TemporaryDirectory() as tmp:
            s = wall(CLI + ["evaluate", "--task", "phi2", "--episodes", "100", "--json", str(Path(tmp) / "phi2.json")])
        print(f"torchrl-stl evaluate --task phi2 --episodes 100: {s:.1f} s")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
