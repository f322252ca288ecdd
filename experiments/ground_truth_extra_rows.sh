#!/usr/bin/env bash
# Extra rows of the ground-truth table (docs/RESULTS.md, "The robot does what the formula says"):
# value shields with a distance-calibrated threshold, and the planner without its sticky candidates.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=docs/results/ground_truth
TRAJ=${TRAJ:-runs/trajectories}
mkdir -p "$OUT" "$TRAJ"
EP=${EPISODES:-100}
SMALL=torchrl_stl/assets/zones/dynamics_256
run() { local name=$1; shift; [ -f "$OUT/$name.json" ] && { echo "skip $name (exists)"; return; }
        echo "== $name"; OMP_NUM_THREADS=1 $PY -m torchrl_stl evaluate --episodes "$EP" "$@" --json "$OUT/$name.json.tmp" \
        --trajectories "$TRAJ/$name.pt" && mv "$OUT/$name.json.tmp" "$OUT/$name.json"; }
for t in phi1 phi2 phi3; do
  run "gt_default_shield05_${t}" --task $t --shield 0.5                          # reach-avoid options + shield
  [ $t = phi3 ] && continue  # no avoid set: nothing to shield or search
  run "gt_shield05_${t}" --paper --task $t --avoid formula --shield 0.5 --dynamics $SMALL   # paper skills + shield
  run "gt_nosticky_${t}" --task $t --shield off --sticky 0 --switch-penalty 0    # uniform CEM candidates, no shield
done
