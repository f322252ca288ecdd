"""DeepLTL's faithfulness check: a policy trained in a ZoneEnv configured like DeepLTL's zones
(``configs/deepltl_faithful.json``) on DeepLTL's six finite zones tasks, scored as the original scores
them (an episode ends on success, violation, a wall or after 1000 steps; the policy's mean action),
against the success rates DeepLTL reports (docs/deepltl.md, "Faithfulness"). Passes when every
task's success is within 0.05 of the reported figure. Writes one result JSON.

    python experiments/deepltl_faithfulness.py --policy runs/deepltl_faithful \
        --out docs/results/baselines/deepltl/faithfulness.json
    python experiments/deepltl_faithfulness.py --policy runs/deepltl_faithful --episodes 20 --only zones1 --out /tmp/f.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from torchrl_stl.baselines.deepltl import load_deepltl
from torchrl_stl.baselines.deepltl_faithful import (
    DEEPLTL_COLORS,
    DEEPLTL_FINITE_TASKS,
    DEEPLTL_MAX_STEPS,
    DEEPLTL_ZONE_ENV,
    finite_task_success,
)

TOLERANCE = 0.05


def check_policy(policy, *, any_env: bool) -> None:
    """Refuses (one line) a policy not trained in DeepLTL's zones, unless ``any_env``."""
    env = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in policy.meta.get("env", {}).items()}
    if tuple(policy.props) != DEEPLTL_COLORS:
        raise ValueError(f"the policy's propositions {policy.props} are not DeepLTL's colours; train one with "
                         f"configs/deepltl_faithful.json")
    if env != DEEPLTL_ZONE_ENV and not any_env:
        raise ValueError(f"the policy was trained with ZoneEnv options {env}, not DeepLTL's {DEEPLTL_ZONE_ENV} "
                         f"(configs/deepltl_faithful.json); --any-env evaluates it anyway")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="policy or run folder of train-deepltl")
    p.add_argument("--episodes", type=int, default=500, help="episodes per task (default 500, as the original)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--batch", type=int, default=100, help="episodes run at once")
    p.add_argument("--only", help="comma-separated task names (default: all of " + ", ".join(DEEPLTL_FINITE_TASKS) + ")")
    p.add_argument("--sample", action="store_true", help="sample actions (the original uses the mean in zones)")
    p.add_argument("--any-env", action="store_true", help="evaluate a policy trained with other ZoneEnv options")
    p.add_argument("--out", required=True, help="result JSON")
    args = p.parse_args(argv)
    names = args.only.split(",") if args.only else list(DEEPLTL_FINITE_TASKS)
    unknown = [n for n in names if n not in DEEPLTL_FINITE_TASKS]
    if unknown or args.episodes < 1 or args.batch < 1:
        print(f"deepltl_faithfulness: unknown tasks {unknown} (known: {', '.join(DEEPLTL_FINITE_TASKS)})" if unknown
              else "deepltl_faithfulness: --episodes and --batch must be >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    try:
        policy = load_deepltl(args.policy)
        check_policy(policy, any_env=args.any_env)
    except ValueError as e:
        print(f"deepltl_faithfulness: {e}", file=sys.stderr)
        return 2
    rows = []
    for name in names:
        formula, original, reported, reported_steps = DEEPLTL_FINITE_TASKS[name]
        t0 = time.perf_counter()
        res = finite_task_success(policy, formula, episodes=args.episodes, seed=args.seed, batch=args.batch,
                                  max_steps=DEEPLTL_MAX_STEPS, deterministic=not args.sample)
        row = {"task": name, "formula": formula, "original_formula": original, "reported_success_rate": reported,
               "reported_mean_steps": reported_steps, **res, "difference": res["success_rate"] - reported,
               "within_tolerance": abs(res["success_rate"] - reported) <= TOLERANCE,
               "wall_s": time.perf_counter() - t0}
        rows.append(row)
        print(f"{name}  {original:50s} SR {res['success_rate']:.3f} (reported {reported:.3f}, "
              f"{'ok' if row['within_tolerance'] else 'OFF'})  steps {res['mean_steps'] or float('nan'):.0f} "
              f"(reported {reported_steps:.0f})", flush=True)
    out = {"policy": str(args.policy), "policy_frames": policy.manifest.get("frames"), "env": policy.meta.get("env"),
           "episodes": args.episodes, "seed": args.seed, "deterministic": not args.sample, "tolerance": TOLERANCE,
           "passed": all(r["within_tolerance"] for r in rows), "command": "python " + " ".join(sys.argv),
           "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"{'passed' if out['passed'] else 'not passed'}: every task within {TOLERANCE} of DeepLTL's figures"
          f" -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
