#!/usr/bin/env bash
# The paper's experiments on the shipped assets; each run writes docs/results/paper_tables/<name>.json
# (the robot and grad rows: docs/results/ground_truth/<name>.json).
#   experiments/paper_tables.sh table2      # Table II: STLSP (rs, 10,000, open loop) and the VFS baseline
#   experiments/paper_tables.sh beyond      # CEM / MPPI open loop, CEM closed loop (small dynamics model)
#   experiments/paper_tables.sh table1      # Table I: eps_reach x eps_avoid on phi1 (small dynamics model)
#   experiments/paper_tables.sh robot       # reach-avoid options vs the paper's setting and a value shield
#   experiments/paper_tables.sh grad        # the default setting with the gradient planner (--planner grad)
#   experiments/ground_truth_extra_rows.sh           # + the default (options + shield 0.5), shield 0.5 on the paper skills
# table2 / beyond / table1 run the paper's configuration (--paper: its reach skills and dynamics).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
PAPER_OUT=docs/results/paper_tables GT_OUT=docs/results/ground_truth
mkdir -p "$PAPER_OUT" "$GT_OUT"
OUT=$PAPER_OUT
EP=${EPISODES:-100}
SMALL=torchrl_stl/assets/zones/dynamics_256
TRAJ=${TRAJ:-runs/trajectories}  # the physical traces (--trajectories; ~2 MB a run, not in the repo)
mkdir -p "$TRAJ"
run() { local name=$1; shift; [ -f "$OUT/$name.json" ] && { echo "skip $name (exists)"; return; }
        echo "== $name"; OMP_NUM_THREADS=1 $PY -m torchrl_stl evaluate --episodes "$EP" "$@" --json "$OUT/$name.json.tmp" \
        --trajectories "$TRAJ/$name.pt" && mv "$OUT/$name.json.tmp" "$OUT/$name.json"; }
case "${1:-all}" in
  table2|all)
    for t in phi1 phi2 phi3; do
      run "t2_stlsp_rs_${t}" --paper --task $t --planner rs --candidates 10000
      run "t2_vfs_${t}" --paper --task $t --planner vfs --candidates 10000
    done ;;&
  beyond|all)
    for t in phi1 phi2 phi3; do
      run "small_rs_${t}" --paper --task $t --planner rs --candidates 10000 --dynamics $SMALL
      run "small_cem_${t}" --paper --task $t --planner cem --candidates 10000 --dynamics $SMALL
      run "small_mppi_${t}" --paper --task $t --planner mppi --candidates 10000 --dynamics $SMALL
      run "small_cem_closed_${t}" --paper --task $t --planner cem --candidates 4000 --closed-loop --dynamics $SMALL
    done ;;&
  table1|all)
    for er in 0.7 0.8 0.9; do for ea in 0.1 0.2 0.3; do
      run "t1_rs_er${er}_ea${ea}" --paper --task phi1 --planner rs --candidates 10000 --eps-reach $er --eps-avoid $ea --dynamics $SMALL
    done; done ;;&
  robot|all)
    OUT=$GT_OUT
    for t in phi1 phi2 phi3; do
      # the default setting includes the skills' value shield (0.5) since these rows ran: --shield off
      run "gt_default_${t}" --task $t --shield off                      # reach-avoid options alone
      run "gt_default_closed_${t}" --task $t --shield off --closed-loop
      run "gt_search_${t}" --task $t --shield off --avoid search        # the planner picks the avoid sets too
      run "gt_reach_only_${t}" --task $t --shield off --avoid none      # the new skills without avoid sets
      run "gt_shield_${t}" --paper --task $t --avoid formula --shield 0.85   # the paper's skills + a value shield
      run "gt_paper_${t}" --paper --task $t --dynamics $SMALL           # the paper's setting (2 x 256 model)
    done ;;&
  grad|all)
    OUT=$GT_OUT
    for t in phi1 phi2 phi3; do
      run "gt_grad_${t}" --task $t --planner grad                       # the default setting, gradient planner
    done ;;
esac
