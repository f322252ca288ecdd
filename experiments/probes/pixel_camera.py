"""How the ManiSkill policy camera was chosen (issue 14): rendering speed per image size, the
process-parallel rendering speed, and how often the arm hides the cube and the discs per camera pose.

    python experiments/probes/pixel_camera.py --json docs/results/pixels/bench_pixel_camera.json

* ``speed``: frames/s of one ``ManiSkillZonesEnv(pixels=True)`` stepping random actions, per image size
  (median of ``--repeats``, ``--steps`` each), one thread;
* ``parallel``: frames/s of a TorchRL ``ParallelEnv`` of 1 and 2 such envs (random actions);
* ``visibility``: per camera pose, over ``--episodes`` pushes of 40 steps (the shipped
  state-based reach-only push skill, random goals, seed 3), the fraction of 64 x 64 frames where the cube and each disc
  cover at least 3 pixels of ManiSkill's segmentation image.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")

POSES = {  # eye, target (table frame)
    "far corner (the earlier camera)": ([0.3, 0.22, 0.5], [-0.02, 0.0, 0.0]),
    "side, high (POLICY_CAMERA)": ([-0.06, 0.5, 0.65], [-0.06, 0.0, 0.0]),
    "front, high": ([0.4, 0.0, 0.75], [-0.06, 0.0, 0.0]),
    "corner, high": ([0.3, 0.35, 0.75], [-0.06, 0.0, 0.0]),
}


def speed(size: int, steps: int, repeats: int) -> float:
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    env = ManiSkillZonesEnv(1, goal="random", seed=0, pixels=True, image_size=size, max_episode_steps=0)
    td = env.reset()
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            td["action"] = torch.rand(1, 2) * 2 - 1
            td = env.step(td)["next"]
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return statistics.median(rates)


def _pixel_env(seed: int):
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    return ManiSkillZonesEnv(1, goal="random", seed=seed, pixels=True, image_size=64, max_episode_steps=100)


def parallel(workers: int, steps: int) -> float:
    from torchrl.envs import ParallelEnv

    env = ParallelEnv(workers, [functools.partial(_pixel_env, i) for i in range(workers)], serial_for_single=True)
    env.rollout(5)
    t0 = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    rate = steps * workers / (time.perf_counter() - t0)
    env.close()
    return rate


@torch.no_grad()
def visibility(name: str, episodes: int) -> dict:
    from mani_skill.utils import sapien_utils

    from torchrl_stl.envs.maniskill import ZONE_COLORS, ManiSkillZonesEnv
    from torchrl_stl.setup import load_skills

    skills = load_skills(env="maniskill", paper=True)  # the reach-only push skill
    eye, at = POSES[name]
    env = ManiSkillZonesEnv(1, goal="random", seed=3, max_episode_steps=0, obs_mode="rgb+segmentation",
                            sensor_configs=dict(width=64, height=64, pose=sapien_utils.look_at(eye, at).sp))
    names = {i: getattr(a, "name", "") for i, a in env.raw.segmentation_id_map.items()}
    targets = {"cube": [i for i, n in names.items() if n == "cube"],
               **{c: [i for i, n in names.items() if n == f"zone_{c}"] for c in ZONE_COLORS}}
    seen = {key: [] for key in targets}
    for _ in range(episodes):
        td = env.reset()
        for _ in range(40):
            td["action"] = skills.act(td["observation"], td["goal"])
            td = env.step(td)["next"]
            seg = env.raw.get_obs()["sensor_data"]["base_camera"]["segmentation"][0, ..., 0]
            for key, ids in targets.items():
                seen[key].append(int(sum(int((seg == i).sum()) for i in ids)) >= 3)
    env.close()
    return {key: sum(v) / len(v) for key, v in seen.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    out = {"speed_fps": {size: speed(size, a.steps, a.repeats) for size in (128, 96, 64, 48)},
           "parallel_fps": {w: parallel(w, 3 * a.steps) for w in (1, 2)},
           "visibility": {name: visibility(name, a.episodes) for name in POSES}}
    print(json.dumps(out, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
