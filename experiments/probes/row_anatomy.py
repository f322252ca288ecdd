"""What a ManiSkill Table II row's failures were, and how it compares with another row on the same
episodes (issue 14's per-episode analysis).

Reads the JSON of ``torchrl-stl evaluate --json`` and the ``--trajectories`` file beside it (the
cube's trace at every low-level step, the discs and the roles) and reports:

- task success and, against ``--baseline`` (another row's JSON, the same ``--seed`` and episodes),
  the episodes won and lost (a paired count: which episodes changed outcome);
- per failed episode whether the cube left the reachable box (:data:`WORKSPACE`) and when: in the
  first ``--start-steps`` steps of an option that followed a reached goal (the next push knocked
  the cube out of the disc it lay in), or later in a push;
- options whose cube came to rest inside their goal disc and was then pushed out of it again within
  the same option (the hold released: what ``hold_latch`` prevents).

    python experiments/probes/row_anatomy.py docs/results/pixels/ms_pixels_2cam_phi3.json \\
        --trajectories runs/ms_pixels_2cam_phi3.pt --baseline docs/results/pixels/ms_pixels_phi3.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from torchrl_stl.envs.maniskill import WORKSPACE  # noqa: E402


def paired(row: list[dict], base: list[dict]) -> dict:
    """Episodes where the two rows' task success differs (the same episodes, in order)."""
    if len(row) != len(base):
        raise ValueError(f"the rows have {len(row)} and {len(base)} episodes; compare rows of the same episodes")
    won = sum(a["task_success"] and not b["task_success"] for a, b in zip(row, base))
    lost = sum(b["task_success"] and not a["task_success"] for a, b in zip(row, base))
    return {"won": won, "lost": lost}


def anatomy(row: list[dict], traj: dict, start_steps: int = 15, box=WORKSPACE) -> dict:
    """Where the cube left ``box`` in the failed episodes, and re-pushes out of a reached goal."""
    cube, colours, tau, radius = traj["robot_pos"], list(traj["colors"]), int(traj["tau"]), float(traj["radius"])
    discs = traj["zone_pos"][:, :, 0]
    x0, x1, y0, y1 = box
    out = {"failed": 0, "lost": 0, "lost_at_push_start": 0, "lost_mid_push": 0, "repushed_options": 0,
           "repushed_episodes_failed": 0, "lost_episodes": []}
    for e, ep in enumerate(row):
        trace = cube[e]
        goals = [discs[e, colours.index(s.split(" ")[0])] for s in ep["skills"]]
        repushed = False
        for o, goal in enumerate(goals):  # rest in the goal, then out of it again, within the option
            seg = trace[o * tau:(o + 1) * tau + 1]
            moved = (seg[1:] - seg[:-1]).norm(dim=-1)
            inside = (seg - goal).norm(dim=-1) < radius
            rest = next((s for s in range(2, len(moved)) if inside[s] and float(moved[s - 2:s + 1].max()) < 1e-3), None)
            if rest is not None and bool((~inside[rest:]).any()) and bool((moved[rest:] > 5e-3).any()):
                out["repushed_options"] += 1
                repushed = True
        if ep["task_success"]:
            continue
        out["failed"] += 1
        out["repushed_episodes_failed"] += repushed
        outside = (trace[:, 0] < x0) | (trace[:, 0] > x1) | (trace[:, 1] < y0) | (trace[:, 1] > y1)
        if not bool(outside.any()):
            continue
        step = int(outside.float().argmax())
        option = min((step - 1) // tau, len(goals) - 1)
        into = step - option * tau
        before = goals[option - 1] if option > 0 else None
        start = option * tau
        rested = before is not None and float((trace[start] - before).norm()) < radius
        kind = "lost_at_push_start" if rested and into <= start_steps else "lost_mid_push"
        out["lost"] += 1
        out[kind] += 1
        out["lost_episodes"].append({"episode": e, "step": step, "option": option, "kind": kind,
                                     "exit": [round(v, 3) for v in trace[step].tolist()]})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("row", help="a row's JSON (torchrl-stl evaluate --json)")
    p.add_argument("--trajectories", help="its --trajectories file (the failures' anatomy)")
    p.add_argument("--baseline", help="another row's JSON on the same episodes (the paired count)")
    p.add_argument("--start-steps", type=int, default=15)
    p.add_argument("--json")
    a = p.parse_args(argv)
    try:
        row = json.loads(Path(a.row).read_text())["per_episode"]
        res = {"row": a.row, "episodes": len(row), "task_success": sum(e["task_success"] for e in row) / len(row)}
        if a.baseline:
            res["against"] = {"baseline": a.baseline, **paired(row, json.loads(Path(a.baseline).read_text())["per_episode"])}
        if a.trajectories:
            res["anatomy"] = anatomy(row, torch.load(a.trajectories, weights_only=False), a.start_steps)
    except (OSError, KeyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    text = json.dumps(res, indent=1)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
