"""ManiSkillZonesEnv speed on the CPU backend (one env, one thread): TorchRL steps/s with random
actions and reset time, median of repeats; with --pixels also the 128 x 128 RGB camera.

    python benchmarks/maniskill_env.py --json docs/results/speed/bench_maniskill_env.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")


def measure(pixels: bool, steps: int, repeats: int) -> dict:
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    env = ManiSkillZonesEnv(1, goal="random", seed=0, pixels=pixels, max_episode_steps=0)
    td = env.reset()
    rates, resets = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            td["action"] = torch.rand(1, env.action_dim) * 2 - 1
            td = env.step(td)["next"]
        rates.append(steps / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        td = env.reset()
        resets.append(1e3 * (time.perf_counter() - t0))
    env.close()
    return {"pixels": pixels, "steps_per_s_median": statistics.median(rates), "reset_ms_median": statistics.median(resets),
            "steps": steps, "repeats": repeats}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--pixels", action="store_true", help="also time the RGB camera observation")
    p.add_argument("--json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = [measure(False, a.steps, a.repeats)]
    if a.pixels:
        rows.append(measure(True, max(20, a.steps // 10), a.repeats))
    print(json.dumps(rows, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
