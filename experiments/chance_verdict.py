"""The two verdicts of a formula battery's episodes against the ground truth: the robustness verdict
(the plan's predicted robustness > 0) and the chance verdict (its success probability under the
dynamics' held-out errors > 1/2), recounted from each template's per-episode records.

    python experiments/chance_verdict.py docs/results/generalisation/battery/zones_final \
        --out docs/results/generalisation/battery/zones_final/verdicts.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_stl.metrics import verdict_agreement


def verdicts(path: Path) -> dict:
    """One template's row: task success, both verdicts' agreement (the chance's ``None`` where an
    episode has no chance) and the mean chance."""
    d = json.loads(path.read_text())
    per = d["per_episode"]
    ok = [bool(e["task_success"]) for e in per]
    probs = [e.get("success_probability") for e in per]
    has = all(p is not None for p in probs)
    return {"template": d["template"], "feasible": d["feasible"], "episodes": len(per),
            "task_success_rate": sum(ok) / len(per),
            "verdict_agreement": verdict_agreement([e["predicted_robustness"] for e in per], ok),
            "chance_verdict_agreement": verdict_agreement([p - 0.5 for p in probs], ok) if has else None,
            "success_probability_mean": sum(probs) / len(per) if has else None,
            "episodes_where_they_differ": sum((e["predicted_robustness"] > 0) != (p > 0.5)
                                              for e, p in zip(per, probs)) if has else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("battery", help="a folder of experiments/formula_battery.py (its summary.json names the templates; "
                                   "without one, the templates done so far)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    folder = Path(args.battery)
    if (folder / "summary.json").is_file():  # the battery's order
        names = [r["template"] for r in json.loads((folder / "summary.json").read_text())["rows"]]
    else:  # a battery still running: the templates done so far, in the battery's order
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from formula_battery import TEMPLATES

        names = [n for n in TEMPLATES if (folder / f"{n}.json").is_file()]
    if not names:
        print(f"chance_verdict: {folder} has no template rows (run experiments/formula_battery.py)", file=sys.stderr)
        return 2
    rows = [verdicts(folder / f"{n}.json") for n in names]
    cmd = f"python experiments/chance_verdict.py {args.battery} --out {args.out}"
    Path(args.out).write_text(json.dumps({"rows": rows, "command": cmd}, indent=1) + "\n")
    for r in rows:
        c = "n/a" if r["chance_verdict_agreement"] is None else f"{r['chance_verdict_agreement']:.2f}"
        print(f"{r['template']:26s} task {r['task_success_rate']:.2f} robustness {r['verdict_agreement']:.2f} chance {c}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
