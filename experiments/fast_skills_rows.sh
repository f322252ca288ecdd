#!/usr/bin/env bash
# Issue 11's training target: the reach-avoid options trained with the short budget
# (configs/zones_reach_avoid_fast.json, 10.8 min; kept in checkpoints/reach_avoid_fast/skills) do the
# tasks as well as the shipped 20 M-step options. Both get dynamics from the same recipe and are
# evaluated on the same seeds, machine and dtype (docs/RESULTS.md, "The skills").
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
CLI=${CLI:-.venv/bin/torchrl-stl}
FAST=checkpoints/reach_avoid_fast/skills
mkdir -p runs docs/results
[ -f runs/ra_fast_data/.done ] || { $CLI collect --skills $FAST --out runs/ra_fast_data --transitions 40000 --seed 0 \
    && touch runs/ra_fast_data/.done; }
[ -f runs/ra_fast_dyn/dynamics.pt ] || $CLI train-dynamics --data runs/ra_fast_data --out runs/ra_fast_dyn --hidden 256,256
$CLI evaluate-dynamics --skills $FAST --model runs/ra_fast_dyn --episodes 500 --json docs/results/dynamics/fast_dynamics.json
for t in phi1 phi2 phi3; do
  $CLI evaluate --task $t --episodes 100 --skills $FAST --dynamics runs/ra_fast_dyn --json docs/results/ground_truth/gt_fast_$t.json
  $CLI evaluate --task $t --episodes 100 --json docs/results/ground_truth/gt_default_rerun_$t.json
done
