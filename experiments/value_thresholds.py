"""What a value threshold means for a skill library: values at reset states, the share of random
layouts where ``G (V_j < eps)`` is already false at t = 0, and the distance to the zone edge at
which the value crosses a level (robot placed uniformly in the arena, random heading).

    python experiments/value_thresholds.py --layouts 20000 --json docs/results/skills/bench_value_thresholds.json
    python experiments/value_thresholds.py --paper          # the paper's reach skills
"""

from __future__ import annotations

import argparse
import json

import torch
from tensordict import TensorDict

from torchrl_stl.assets import default_skills_path
from torchrl_stl.envs import ZoneEnv
from torchrl_stl.modules import SkillLibrary


@torch.no_grad()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skills", help="skill folder (default: the shipped default skills)")
    ap.add_argument("--paper", action="store_true", help="the paper's reach skills")
    ap.add_argument("--layouts", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    lib = SkillLibrary.load(args.skills or default_skills_path(paper=args.paper))
    env = ZoneEnv([args.layouts], goal=None, seed=args.seed)
    td = env.reset()
    v0 = lib.values(td["observation"])  # [N, k] at reset states (>= 0.7 m from every zone edge)
    out = {"skills": str(args.skills or default_skills_path(paper=args.paper)), "layouts": args.layouts,
           "start_value_quantiles": {str(q): [float(x) for x in v0.quantile(q, dim=0)] for q in (0.5, 0.9, 0.99, 1.0)},
           "false_at_t0": {}, "edge_distance_at_value": {}}
    for eps in (0.2, 0.3, 0.5, 0.7, 0.8, 0.9):
        out["false_at_t0"][str(eps)] = float((v0 >= eps).any(-1).float().mean())  # some colour already >= eps
    g = torch.Generator().manual_seed(args.seed + 1)
    pos = torch.rand(args.layouts, 2, generator=g) * 4.6 - 2.3
    placed = env.reset(TensorDict({"robot_pos": pos, "zone_pos": td["zone_pos"]}, [args.layouts]), set_state=True)
    v = lib.values(placed["observation"])
    edge = (placed["zone_pos"] - pos[:, None, None, :]).norm(dim=-1).amin(-1) - env.zone_radius  # [N, k]
    outside = edge > 0
    out["max_value_outside"] = float(v[outside].max())
    out["value_quantiles_outside"] = {str(q): float(v[outside].quantile(q)) for q in (0.99, 0.999)}
    for level in (0.2, 0.3, 0.5, 0.7, 0.8):
        sel = ((v - level).abs() < 0.02) & outside
        out["edge_distance_at_value"][str(level)] = float(edge[sel].median()) if bool(sel.any()) else None
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
