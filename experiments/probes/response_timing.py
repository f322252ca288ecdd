"""How long the response pattern's consequent takes on the physical trace: for each episode of an
``evaluate --trajectories`` run of ``F (i) & G (i -> F[0,c] j)``, the distance between the zones
bound to ``i`` and ``j``, the low-level step of the first entry into ``i`` and the steps from it to
the first entry into ``j`` (``None``: the robot never got there), with the task's outcome.

    torchrl-stl evaluate --env maniskill --task "F[0,2] (i > 0.9) & G[0,3] ((i > 0.9) -> F[0,2] (j > 0.9))" \\
        --episodes 50 --seed 7 --trajectories /tmp/response.traj.pt --json /tmp/response.json
    python experiments/probes/response_timing.py /tmp/response.traj.pt /tmp/response.json \\
        --out docs/results/generalisation/battery/maniskill_response_chance/response_timing.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_stl.recipes import load_trajectories


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("trajectories")
    p.add_argument("result", help="the evaluate --json of the same run")
    p.add_argument("--against", help="another evaluate --json of the same episodes: episodes won / lost against it")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    t = load_trajectories(args.trajectories)
    res = json.loads(Path(args.result).read_text())
    zones = t["layout"]["zone_pos"][:, :, 0] if t.get("layout") else None
    regions, roles = t["regions"], t["roles"]
    rows = []
    for e, rec in enumerate(res["per_episode"]):
        i, j = int(roles[e, 0]), int(roles[e, 1])
        inside_i = (regions[e, :, i] > 0).nonzero().flatten()
        entry = int(inside_i[0]) if inside_i.numel() else None
        to_j = None
        if entry is not None:
            later = (regions[e, entry:, j] > 0).nonzero().flatten()
            to_j = int(later[0]) if later.numel() else None
        rows.append({"episode": e, "task_success": rec["task_success"], "infeasible": rec["infeasible"],
                     "zone_distance": None if zones is None else float((zones[e, i] - zones[e, j]).norm()),
                     "first_entry_i": entry, "steps_i_to_j": to_j})
    ok = [r["steps_i_to_j"] for r in rows if r["task_success"] and r["steps_i_to_j"] is not None]
    failed = [r for r in rows if not r["task_success"]]
    summary = {"episodes": len(rows), "successes": len(rows) - len(failed),
               "steps_i_to_j_of_successes": [min(ok), max(ok)] if ok else None,
               "failures_never_reaching_j": sum(r["steps_i_to_j"] is None for r in failed),
               "failures_reaching_j_late": sum(r["steps_i_to_j"] is not None for r in failed),
               "tau": int(t["tau"]),
               "command": f"python experiments/probes/response_timing.py {args.trajectories} {args.result} --out {args.out}"}
    if args.against:
        other = json.loads(Path(args.against).read_text())["per_episode"]
        mine = res["per_episode"]
        summary["won"] = sum(a["task_success"] and not b["task_success"] for a, b in zip(mine, other))
        summary["lost"] = sum(b["task_success"] and not a["task_success"] for a, b in zip(mine, other))
        summary["command"] += f" --against {args.against}"
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
