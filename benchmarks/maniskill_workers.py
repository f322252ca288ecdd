"""ManiSkill over worker processes: push-skill training (TD3 + HER) and VFS collection, 1 process
against simulator workers. Run it on an otherwise idle machine:

    python benchmarks/maniskill_workers.py --json docs/results/scale/bench_maniskill_workers.json

Training: ``train_skills_her`` from scratch with the default config for ``--frames`` steps
(``--warmup`` of them random), no evaluation until the end (one episode per colour) and no
checkpoint, with ``workers = 0`` (one process acts and learns), 1 and 2 (simulator workers that
play while the learner learns). Steps/s is the frames over the recipe's own clock, which starts
once the workers' simulators are built (their start-up is reported apart, as ``setup_s``).
Collection: ``collect`` of ``--transitions`` VFS transitions with the shipped state-based skills,
``--workers`` 1 and 2 (Ray; one episode per batch), transitions/s over the recipe's clock.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def train(workers: int, frames: int, warmup: int, tmp: Path) -> dict:
    from torchrl_stl.recipes.train_skills_her import HERTrainConfig, train_skills_her

    cfg = HERTrainConfig(total_frames=frames, warmup=warmup, eval_every=0, eval_episodes=1,
                         checkpoint_every=10 * frames, logger="", workers=workers)
    t = time.perf_counter()
    res = train_skills_her(cfg, tmp / f"her_w{workers}", progress=False)
    total = time.perf_counter() - t
    return {"workers": workers, "frames": res["frames"], "wall_s": res["wall_s"], "total_s": total,
            "setup_s": total - res["wall_s"], "steps_per_s": res["frames"] / res["wall_s"]}


def collect_rate(workers: int, transitions: int, tmp: Path) -> dict:
    from torchrl_stl.recipes.collection import CollectConfig, collect

    cfg = CollectConfig(transitions=transitions, horizon=6, skills="torchrl_stl/assets/maniskill/reach_avoid")
    t = time.perf_counter()
    meta = collect(cfg, tmp / f"data_w{workers}", progress=False, workers=workers)
    total = time.perf_counter() - t
    run = meta["this_run"]
    wall = run.get("wall_s", total)
    return {"workers": workers, "transitions": transitions, "wall_s": wall, "total_s": total,
            "transitions_per_s": transitions / wall, "low_level_steps_per_s": transitions * 50 / wall}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=4000)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--transitions", type=int, default=120)
    p.add_argument("--skip", choices=["train", "collect"], action="append", default=[])
    p.add_argument("--json")
    args = p.parse_args()
    torch.set_num_threads(1)
    from torchrl_stl.distributed import ray_session

    out: dict = {"frames": args.frames, "warmup": args.warmup, "threads": 1}
    with tempfile.TemporaryDirectory() as d, ray_session(2):
        tmp = Path(d)
        if "train" not in args.skip:
            out["train"] = []
            for w in (0, 1, 2):
                out["train"].append(train(w, args.frames, args.warmup, tmp))
                print(json.dumps(out["train"][-1]), flush=True)
        if "collect" not in args.skip:
            out["collect"] = []
            for w in (1, 2):
                out["collect"].append(collect_rate(w, args.transitions, tmp))
                print(json.dumps(out["collect"][-1]), flush=True)
    if "train" in out:
        base = out["train"][0]["steps_per_s"]
        out["train_speedup"] = {str(r["workers"]): r["steps_per_s"] / base for r in out["train"]}
    if "collect" in out:
        out["collect_speedup_2_over_1"] = out["collect"][1]["transitions_per_s"] / out["collect"][0]["transitions_per_s"]
    print(json.dumps({k: v for k, v in out.items() if "speedup" in k}, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
