"""Would a second camera show the cube where the policy camera does not? (issue 14)

The pixel skills' errors come from the frames of a push, where the gripper stands between the side
camera and the cube. This probe runs chained pushes as a plan runs them (the shipped state-based
reach-avoid skills on the true scene, relayed goals and avoid sets, ``--steps`` steps per layout)
and renders ManiSkill's segmentation image from every candidate pose at every step (the one sensor
moved from pose to pose). Per pose, and per pair of the policy camera with another pose, it reports
how often the cube covers at least ``--min-pixels`` pixels at 64 x 64, over all frames and over the
frames of a push (the gripper within 7 cm of the cube in the plane), and the median pixel count
on those.

    python experiments/probes/pixel_second_camera.py --layouts 12 --json docs/results/pixels/bench_pixel_second_camera.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")

POLICY = "side, high (POLICY_CAMERA)"
POSES = {  # eye, target (table frame)
    POLICY: ([-0.06, 0.5, 0.65], [-0.06, 0.0, 0.0]),
    "other side, high": ([-0.06, -0.5, 0.65], [-0.06, 0.0, 0.0]),
    "front, high": ([0.4, 0.0, 0.75], [-0.06, 0.0, 0.0]),
    "far corner": ([0.3, 0.22, 0.5], [-0.02, 0.0, 0.0]),
    "corner, other side": ([0.3, -0.35, 0.75], [-0.06, 0.0, 0.0]),
}
PUSH_RADIUS = 0.07  # m: the gripper this close to the cube (in the plane) counts as pushing


@torch.no_grad()
def probe(layouts: int, steps: int, seed: int, min_pixels: int) -> dict:
    from mani_skill.utils import sapien_utils

    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv
    from torchrl_stl.envs.maniskill.dagger import DAggerPolicy
    from torchrl_stl.setup import load_skills

    teacher = load_skills(env="maniskill")
    env = ManiSkillZonesEnv(1, goal="random", avoid="random", relay=True, workspace=True, seed=seed,
                            max_episode_steps=steps, obs_mode="rgb+segmentation",
                            sensor_configs=dict(width=64, height=64))
    policy = DAggerPolicy(None, teacher, goal_select=teacher.goal_select, clearance=env.detour_clearance,
                          pass_radius=env.detour_pass, generator=torch.Generator(), beta=1.0)
    sensor = env.raw.scene.sensors["base_camera"]
    poses = {name: sapien_utils.look_at(eye, at).sp for name, (eye, at) in POSES.items()}
    cube_ids = [i for i, a in env.raw.segmentation_id_map.items() if getattr(a, "name", "") == "cube"]
    counts = {name: [] for name in POSES}
    pushing, later = [], []
    for _ in range(layouts):
        td = env.reset()
        pushes = 0
        for _ in range(steps):
            goal_before = td["goal"].clone()
            td = env.step(policy(td))
            done = bool(td["next", "done"].any())
            td = td["next"]
            if not torch.equal(goal_before, td["goal"]):
                pushes += 1  # the goal was reached and relayed: the next push starts here
            gap = (env.raw.agent.tcp.pose.p[0, :2] - env.raw.obj.pose.p[0, :2]).norm()
            pushing.append(bool(gap < PUSH_RADIUS))
            later.append(pushes > 0)
            for name, pose in poses.items():
                sensor.camera.set_local_pose(pose)
                env.raw.scene.update_render()
                sensor.capture()
                seg = sensor.get_obs(rgb=False, depth=False, position=False, segmentation=True)["segmentation"]
                counts[name].append(sum(int((seg[0, ..., 0] == i).sum()) for i in cube_ids))
            if done:
                break
    env.close()
    push = [i for i, p in enumerate(pushing) if p]
    push_later = [i for i in push if later[i]]

    def share(seen, idx):
        return sum(seen[i] for i in idx) / max(len(idx), 1)

    every = list(range(len(pushing)))
    out = {"frames": len(every), "push_frames": len(push), "later_push_frames": len(push_later), "poses": {}}
    for name in POSES:
        seen = [c >= min_pixels for c in counts[name]]
        out["poses"][name] = {"cube_seen": share(seen, every), "cube_seen_pushing": share(seen, push),
                              "cube_seen_later_pushes": share(seen, push_later),
                              "median_pixels_pushing": statistics.median(counts[name][i] for i in push) if push else 0}
        if name != POLICY:
            both = [a >= min_pixels or b >= min_pixels for a, b in zip(counts[POLICY], counts[name])]
            out["poses"][name]["with_policy_camera_pushing"] = share(both, push)
            out["poses"][name]["with_policy_camera_later_pushes"] = share(both, push_later)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--layouts", type=int, default=12)
    p.add_argument("--steps", type=int, default=150, help="steps per layout (goals relayed when reached)")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--min-pixels", type=int, default=3)
    p.add_argument("--json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    out = {"layouts": a.layouts, "steps": a.steps, "seed": a.seed, "min_pixels": a.min_pixels,
           "image_size": 64, **probe(a.layouts, a.steps, a.seed, a.min_pixels)}
    print(json.dumps(out, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
