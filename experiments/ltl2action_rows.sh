#!/usr/bin/env bash
# The LTL2Action baseline's numbers in docs/RESULTS.md (issue 15): in-distribution success written
# into the shipped asset's manifest, and its Table II rows with and without progression.
# Usage: experiments/ltl2action_rows.sh [trajectory folder]   (after copying a run's export to the asset)
set -euo pipefail
cd "$(dirname "$0")/.."
TRAJ=${1:-runs/l2a_traj}
mkdir -p "$TRAJ" docs/results
export OMP_NUM_THREADS=1
CLI=${CLI:-.venv/bin/torchrl-stl}
$CLI evaluate-ltl2action --policy torchrl_stl/assets/zones/ltl2action --formulas 200 --update-manifest \
    --json docs/results/baselines/ltl2action_in_distribution.json
for t in phi1 phi2 phi3; do
  $CLI evaluate --planner ltl2action --task $t --episodes 100 --json docs/results/baselines/t2_ltl2action_$t.json \
      --trajectories "$TRAJ/t2_ltl2action_$t.pt"
  $CLI evaluate --planner ltl2action --task $t --episodes 100 --ltl-progression off \
      --json docs/results/baselines/t2_ltl2action_off_$t.json --trajectories "$TRAJ/t2_ltl2action_off_$t.pt"
done
for t in phi1 phi2; do  # the same tasks in the until forms of the training sampler (phi3 has none)
  $CLI evaluate --planner ltl2action --task $t --episodes 100 --ltl-phrasing sampler \
      --json docs/results/baselines/t2_ltl2action_sampler_$t.json --trajectories "$TRAJ/t2_ltl2action_sampler_$t.pt"
done
.venv/bin/python experiments/results_tables.py gt "$TRAJ"/*.pt --radius 0.25 0.5
