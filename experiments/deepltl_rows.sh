#!/usr/bin/env bash
# The DeepLTL baseline's rows in the evaluate harness (issue 36): its in-distribution success (written into
# the policy's manifest), then
# phi1-3 (each JSON holds the timed and the untimed success), the case studies and the formula
# battery (experiments/formula_battery.py's templates), all scored as evaluate --planner ltl2action's
# rows, into docs/results/baselines/deepltl/. A task outside the co-safe fragment is refused with one
# line, kept as OUT/<row>.refused.txt.
# Usage: experiments/deepltl_rows.sh POLICY_FOLDER [EPISODES (default 100)] [OUT (default docs/results/baselines/deepltl)]
set -euo pipefail
cd "$(dirname "$0")/.."
POLICY=${1:?usage: experiments/deepltl_rows.sh POLICY_FOLDER [EPISODES] [OUT]}
EPISODES=${2:-100}
OUT=${3:-docs/results/baselines/deepltl}
mkdir -p "$OUT"
export OMP_NUM_THREADS=1
PY=${PY:-.venv/bin/python}
CLI=${CLI:-"$PY -m torchrl_stl"}

row() {  # row NAME TASK: one evaluate --planner deepltl row, or the refusal's line
  local name=$1 task=$2
  if ! $CLI evaluate --planner deepltl --policy-folder "$POLICY" --task "$task" --episodes "$EPISODES" \
      --json "$OUT/$name.json" 2> "$OUT/$name.err" < /dev/null; then
    mv "$OUT/$name.err" "$OUT/$name.refused.txt"
    echo "$name: $(cat "$OUT/$name.refused.txt")"
  fi
  rm -f "$OUT/$name.err"
}

$CLI evaluate-deepltl --policy "$POLICY" --episodes 200 --update-manifest --json "$OUT/in_distribution.json"
for t in phi1 phi2 phi3; do row "t2_deepltl_$t" "$t"; done
for c in phi_a phi_b phi_c; do row "case_$c" "$c"; done
# the battery's templates at evaluate's default horizon and thresholds (ZoneEnv's)
$PY - <<'PYEOF' > "$OUT/battery_templates.txt"
import sys
sys.path.insert(0, "experiments")
from formula_battery import TEMPLATES, template_text
from torchrl_stl.envs import get_env
s = get_env("zones").settings
for name in TEMPLATES:
    print(name, template_text(name, horizon=s["horizon"], eps_reach=s["eps_reach"], eps_avoid=s["eps_avoid"]), sep="\t")
PYEOF
while IFS=$'\t' read -r name text; do row "battery_$name" "$text"; done < "$OUT/battery_templates.txt"
