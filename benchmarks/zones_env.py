"""ZoneEnv throughput: env steps/s against batch size, threads, and partial resets.

Each (B, threads) cell runs in its own process so that its peak resident memory is its own.

    python benchmarks/zones_env.py --json docs/results/speed/bench_zones_env.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cell(B: int, threads: int, steps: int) -> dict:
    import torch

    sys.path.insert(0, str(ROOT))
    torch.set_num_threads(threads)
    from torchrl_stl.envs import ZoneEnv

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    env = ZoneEnv([B], goal="random", max_steps=200, seed=0)
    g = torch.Generator().manual_seed(0)
    actions = [torch.rand(B, 2, generator=g) * 2 - 1 for _ in range(16)]
    out = {"B": B, "threads": threads}

    def timed(fn):
        td = env.reset()
        for i in range(5):  # warm-up
            td = fn(td, actions[i % 16])
        reps = []
        for _ in range(5):
            t0 = time.perf_counter()
            for i in range(steps):
                td = fn(td, actions[i % 16])
            reps.append((time.perf_counter() - t0) / steps)
        return statistics.median(reps)

    def raw_step(td, a):  # the pure tensor step, no TorchRL bookkeeping
        td["action"] = a
        return env._step(td)

    def step(td, a):  # EnvBase.step + step_mdp, no resets
        td["action"] = a
        return env.step(td)["next"]

    def step_reset(td, a):  # what a collector does: step, then reset the done envs (mask)
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
        return td

    for name, fn in (("raw_step", raw_step), ("step", step), ("step_and_reset", step_reset)):
        dt = timed(fn)
        out[f"{name}_sps"] = B / dt
        out[f"{name}_us"] = dt * 1e6
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["rss_before_env_mb"] = rss0 / 1024
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[1, 64, 1024, 4096, 16384])
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--json")
    p.add_argument("--cell", nargs=3, type=int, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.cell:
        print(json.dumps(cell(*a.cell)))
        return 0
    rows = []
    for threads in a.threads:
        for B in a.batch:
            env = dict(os.environ, OMP_NUM_THREADS=str(threads))
            res = subprocess.run([sys.executable, __file__, "--cell", str(B), str(threads), str(a.steps)],
                                 capture_output=True, text=True, env=env, check=True)
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
            r = rows[-1]
            print(f"threads {threads}  B {B:6d}  raw {r['raw_step_sps']:12,.0f}  step {r['step_sps']:12,.0f}  "
                  f"step+reset {r['step_and_reset_sps']:12,.0f} steps/s  peak RSS {r['peak_rss_mb']:.0f} MB",
                  flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
