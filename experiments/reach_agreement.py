"""Does "V_i > eps_reach" at a high-level sample mean "in a zone of colour i"?

Runs the same skill for 3 high-level steps of tau low-level steps from random ZoneEnv layouts and
reports, at the end of each step, how often the active skill's value exceeds the threshold, how
often the robot is inside a zone of its colour, and how often the two agree; for the paper's reach
skills (which keep moving after reaching) and for the default reach-avoid skills (which hold at
the goal, value 1 inside).

    python experiments/reach_agreement.py --episodes 500 --json docs/results/skills/bench_reach_agreement.json
"""

from __future__ import annotations

import argparse
import json

import torch

from torchrl_stl.assets import default_skills_path
from torchrl_stl.modules import SkillLibrary
from torchrl_stl.setup import make_skill_env


@torch.no_grad()
def measure(skills, *, on_reach: str, episodes: int, tau: int, steps: int, eps: float, seed: int) -> list[dict]:
    env = make_skill_env(skills, episodes, seed=seed, tau=tau, on_reach=on_reach)
    td = env.reset()
    g = torch.Generator().manual_seed(seed)
    skill = torch.randint(skills.k, (episodes,), generator=g)
    rows = torch.arange(episodes)
    out = []
    for t in range(steps):
        td["action"] = torch.nn.functional.one_hot(skill, env.action_spec.shape[-1])
        td = env.step(td)["next"]
        high = td["vfs"][rows, skill] > eps
        inside = td["inside"][rows, skill]
        out.append({"step": t + 1, "value_above": float(high.float().mean()), "inside": float(inside.float().mean()),
                    "agree": float((high == inside).float().mean()),
                    "inside_given_above": float(inside[high].float().mean()) if bool(high.any()) else None,
                    "median_value": float(td["vfs"][rows, skill].median())})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--tau", type=int, default=100)
    ap.add_argument("--eps", type=float, default=0.9)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    res = {}
    for name, path, on_reach in (("paper reach skills, continue", default_skills_path(paper=True), "continue"),
                                 ("paper reach skills, hold", default_skills_path(paper=True), "hold"),
                                 ("reach-avoid skills, hold (default)", default_skills_path(), "hold")):
        res[name] = measure(SkillLibrary.load(path), on_reach=on_reach, episodes=args.episodes, tau=args.tau,
                            steps=3, eps=args.eps, seed=args.seed)
    print(f"| skills | after step | V > {args.eps} | inside | agree | inside when V > {args.eps} | median V |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, rows in res.items():
        for r in rows:
            ig = "-" if r["inside_given_above"] is None else f"{r['inside_given_above']:.2f}"
            print(f"| {name} | {r['step']} | {r['value_above']:.2f} | {r['inside']:.2f} | {r['agree']:.2f} | {ig} | "
                  f"{r['median_value']:.2f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"config": vars(args), "results": res}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
