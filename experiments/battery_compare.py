"""Two runs of the formula battery side by side, template by template: each run's planner, task
success (with its 95% interval) and verdict agreement (the run's own verdict, and the robustness
verdict), and the episodes one run won and lost against the other on the same seed (same layouts
and region bindings: the rows of both runs are paired by episode index).

    python experiments/battery_compare.py docs/results/generalisation/battery/maniskill \
        docs/results/generalisation/battery/maniskill_auto \
        --out docs/results/generalisation/battery/maniskill_auto/compare.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_stl.metrics import verdict_agreement


def _row(path: Path) -> dict:
    d = json.loads(path.read_text())
    per = d["per_episode"]
    ok = [bool(e["task_success"]) for e in per]
    probs = [e.get("success_probability") for e in per]
    chance = all(p is not None for p in probs)
    # the run's verdict: recorded with the battery's row, else (older rows) the robustness one
    verdict = d.get("verdict", "robustness")
    scores = [p - 0.5 for p in probs] if verdict == "chance" and chance else [e["predicted_robustness"] for e in per]
    return {"planner": d["planner"], "episodes": len(per), "task_success_rate": sum(ok) / len(per),
            "task_success_rate_ci95": d["task_success_rate_ci95"], "verdict": verdict,
            "verdict_agreement": verdict_agreement(scores, ok),
            "robustness_verdict_agreement": verdict_agreement([e["predicted_robustness"] for e in per], ok),
            "planning_time_s_per_episode": d["planning_time_s_per_episode"], "ok": ok,
            "formula": d["formula"], "feasible": d["feasible"], "what": d["what"]}


def compare(before: Path, after: Path) -> list[dict]:
    """One row per template both folders hold (in the order of ``after``'s summary, the others by name)."""
    summary = after / "summary.json"  # its order first (a run with --only lists only its own templates)
    names = [r["template"] for r in json.loads(summary.read_text())["rows"]] if summary.exists() else []
    names += sorted(p.stem for p in after.glob("*.json")
                    if p.stem not in names and not p.stem.startswith(("summary", "verdicts", "compare")))
    rows = []
    for name in names:
        if not (before / f"{name}.json").exists() or not (after / f"{name}.json").exists():
            continue
        a, b = _row(before / f"{name}.json"), _row(after / f"{name}.json")
        if a["formula"] != b["formula"] or a["episodes"] != b["episodes"]:
            raise ValueError(f"{name}: the two runs are not the same template over the same episodes")
        won = sum(y and not x for x, y in zip(a["ok"], b["ok"]))
        lost = sum(x and not y for x, y in zip(a["ok"], b["ok"]))
        rows.append({"template": name, "what": b["what"], "feasible": b["feasible"], "episodes": b["episodes"],
                     "before": {k: v for k, v in a.items() if k not in ("ok", "formula", "feasible", "what")},
                     "after": {k: v for k, v in b.items() if k not in ("ok", "formula", "feasible", "what")},
                     "won": won, "lost": lost})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", help="a folder of experiments/formula_battery.py")
    p.add_argument("after", help="another one, same episodes and seed")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        rows = compare(Path(args.before), Path(args.after))
    except (OSError, ValueError, KeyError) as e:
        print(f"battery_compare: {e}", file=sys.stderr)
        return 2
    cmd = "python experiments/battery_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    Path(args.out).write_text(json.dumps({"command": cmd, "rows": rows}, indent=1) + "\n")
    for r in rows:
        print(f"{r['template']:26s} {r['before']['planner']} {r['before']['task_success_rate']:.2f} -> "
              f"{r['after']['planner']} {r['after']['task_success_rate']:.2f} (won {r['won']}, lost {r['lost']}); "
              f"verdict {r['before']['verdict_agreement']:.2f} -> {r['after']['verdict_agreement']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
