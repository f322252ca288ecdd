"""Is V a calibrated nearness? Compares each skill's value at random start states with
gamma ** (steps its deterministic policy then takes to reach), and maps value thresholds to metres.
Works for the ZoneEnv skills and the ManiSkill push skill (the skills' manifest names the env;
there the distance is the cube's to the goal disc's edge, "facing" = the gripper behind the cube).

    python experiments/skill_calibration.py --json docs/results/skills/bench_skill_calibration.json \
        --plot docs/results/skills/skill_calibration.png
    python experiments/skill_calibration.py --skills torchrl_stl/assets/maniskill/skills --episodes 50 --max-steps 100 \
        --json docs/results/skills/bench_skill_calibration_maniskill.json \
        --plot docs/results/skills/skill_calibration_maniskill.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchrl_stl.envs import ZoneEnv  # noqa: E402
from torchrl_stl.envs.registry import spec_of  # noqa: E402
from torchrl_stl.setup import load_skills  # noqa: E402


@torch.no_grad()
def steps_to_push(skills, n: int, max_steps: int, seed: int):
    """ManiSkill: one simulator, episodes in sequence."""
    from torchrl_stl.envs.registry import make_goal_env

    k = skills.k
    env = make_goal_env("maniskill", 1, goal="random", max_steps=max_steps + 1, seed=seed, **skills.meta.get("env", {}))
    rows = []
    for i in range(k * n):
        g = i // n
        goal = torch.nn.functional.one_hot(torch.tensor([g]), k).float()
        td = env.reset(TensorDict({"goal": goal}, [1]), set_state=True)
        v0 = float(skills.value(td["observation"], goal).clamp(0, 1))
        zone = td["zone_pos"][0, g, 0]
        cube, tcp = td["cube_pos"][0], td["tcp_pos"][0, :2]
        dist = float((zone - cube).norm()) - 0.05
        facing = float(torch.nn.functional.cosine_similarity(cube - tcp, zone - cube, dim=0)) > math.cos(math.pi / 4)
        steps, reached = max_steps + 1, False
        for t in range(max_steps):
            td["action"] = skills.act(td["observation"], goal)
            td = env.step(td)["next"]
            if bool((td["inside"] & (goal > 0.5)).any()):
                steps, reached = t + 1, True
                break
        rows.append((g, v0, steps, reached, dist, facing))
    env.close()
    cols = list(zip(*rows))
    return (torch.tensor(cols[0]), torch.tensor(cols[1]), torch.tensor(cols[2]), torch.tensor(cols[3]),
            torch.tensor(cols[4]), torch.tensor(cols[5]))


@torch.no_grad()
def steps_to_reach(skills, n: int, max_steps: int, seed: int):
    if spec_of(skills).one_simulator:  # ManiSkill
        return steps_to_push(skills, n, max_steps, seed)
    k = skills.k
    goals = torch.arange(k).repeat_interleave(n)
    env = ZoneEnv([k * n], goal="random", max_steps=None, seed=seed, **skills.meta.get("env", {}))
    goal = torch.nn.functional.one_hot(goals, k).float()
    td = env.reset(TensorDict({"goal": goal}, [k * n]), set_state=True)
    v0 = skills.value(td["observation"], goal).clamp(0, 1)
    start = td.clone()
    steps = torch.full((k * n,), max_steps + 1)
    reached = torch.zeros(k * n, dtype=torch.bool)
    for t in range(max_steps):
        td["action"] = skills.act(td["observation"], goal)
        td = env.step(td)["next"]
        hit = (td["inside"] & (goal > 0.5)).any(-1) & ~reached
        steps[hit] = t + 1
        reached |= hit
    # distance from the robot to the nearest goal-colour zone edge, and whether it faces it
    zp = start["zone_pos"][torch.arange(k * n), goals]  # [N, Z, 2]
    rel = zp - start["robot_pos"][:, None]
    d = rel.norm(dim=-1)
    j = d.argmin(-1)
    dist = d.gather(1, j[:, None]).squeeze(1) - 0.25
    bearing = torch.atan2(rel[torch.arange(k * n), j, 1], rel[torch.arange(k * n), j, 0]) - start["robot_heading"]
    facing = torch.cos(bearing) > math.cos(math.pi / 4)
    return goals, v0, steps, reached, dist, facing


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--skills")
    p.add_argument("--episodes", type=int, default=1000, help="start states per skill")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--json")
    p.add_argument("--plot")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    skills = load_skills(a.skills)
    gamma = skills.meta.get("gamma", skills.manifest.get("training_config", {}).get("gamma", 0.99))
    goals, v0, steps, reached, dist, facing = steps_to_reach(skills, a.episodes, a.max_steps, a.seed)
    target = torch.where(reached, gamma ** steps.float(), torch.zeros(()))
    err = v0 - target
    res = {"gamma": gamma, "episodes_per_skill": a.episodes, "max_steps": a.max_steps,
           "mae_v_vs_gamma_pow_steps": float(err.abs().mean()), "bias": float(err.mean()),
           "corr": float(torch.corrcoef(torch.stack([v0, target]))[0, 1])}
    # thresholds: steps by the discount, metres by the measured median distance at that value
    thr = {}
    for eps in (0.1, 0.2, 0.3, 0.7, 0.8, 0.9):
        band = (v0 - eps).abs() < 0.03
        row = {"steps_if_calibrated": math.log(eps) / math.log(gamma)}
        for name, m in (("facing", band & facing), ("any_heading", band)):
            if int(m.sum()) >= 5:
                row[f"median_edge_distance_m_{name}"] = float(dist[m].median())
                row[f"median_steps_to_reach_{name}"] = float(steps[m].float().median())
                row[f"count_{name}"] = int(m.sum())
        thr[str(eps)] = row
    res["thresholds"] = thr
    # how often a predicate V_j < eps already holds at an episode start (a random disc's value there)
    res["start_fraction_below"] = {str(eps): float((v0 < eps).float().mean()) for eps in (0.2, 0.3, 0.5, 0.7)}
    print(json.dumps(res, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        ax = axes[0]
        ax.scatter(target.numpy(), v0.numpy(), s=3, alpha=0.3)
        ax.plot([0, 1], [0, 1], "k--", lw=1)
        ax.set_xlabel(f"gamma^(steps to reach), gamma = {gamma}")
        ax.set_ylabel("V(s0)")
        ax.set_title(f"calibration (MAE {res['mae_v_vs_gamma_pow_steps']:.3f})", fontsize=10)
        ax = axes[1]
        maniskill = spec_of(skills).name == "maniskill"
        labels = ("gripper behind the cube", "other gripper places") if maniskill else ("facing the zone", "other headings")
        for m, lab in ((facing, labels[0]), (~facing, labels[1])):
            ax.scatter(dist[m].numpy(), v0[m].numpy(), s=3, alpha=0.3, label=lab)
        for eps in (0.9, 0.2):
            ax.axhline(eps, ls=":", color="k", lw=0.8)
        ax.set_xlabel("cube to goal disc edge (m)" if maniskill else "distance to nearest goal zone edge (m)")
        ax.set_ylabel("V(s0)")
        ax.legend(fontsize=8, markerscale=3)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
