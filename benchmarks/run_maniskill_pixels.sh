#!/bin/bash
# The ManiSkill pipeline from pixels on the shipped (two-camera) pixel skills: VFS transitions from
# pixels, the VFS dynamics trained on them (with cross-fitted held-out errors: the plans' chance), the
# paper's phi1-3 rows (100 episodes each, ground-truth task success on the physical traces), then the
# dynamics' evaluation on fresh episodes (what the shipped dynamics_pixels' manifest records).
# Run from the repository root: benchmarks/run_maniskill_pixels.sh [RUNS]  (RUNS: run folders, default runs)
# Every step is resumable or short: after a kill, run it again (collect resumes; finished rows are kept).
# Costs here (2 cores, lavapipe rendering two cameras): collection about 48 min on two Ray workers, each row
# 35-45 min (two side by side). The one-camera pipeline of earlier rows: docs/RESULTS.md and data/README.md.
set -e
PY=${PY:-.venv/bin/python}
R=${1:-runs}
tl() { OMP_NUM_THREADS=${THREADS:-2} "$PY" -m torchrl_stl "$@"; }
# a collection started by hand into the same folder: wait for it (the folder is locked while it runs)
while pgrep -f "collect --obs pixels --out $R/ms_pixel_data_2cam" > /dev/null; do sleep 20; done
tl -v collect --obs pixels --out "$R/ms_pixel_data_2cam" --transitions 1200 --horizon 6 --num-envs 10 --workers 2 --resume
test -f "$R/ms_pixel_dyn_2cam/manifest.json" || tl train-dynamics --data "$R/ms_pixel_data_2cam" \
  --out "$R/ms_pixel_dyn_2cam" --hidden 256,256 --error-folds 5
row() {
  test -f "docs/results/ms_pixels_2cam_dyn2_$1.json" && return 0
  THREADS=1 tl evaluate --obs pixels --dynamics "$R/ms_pixel_dyn_2cam" --task "$1" --episodes 100 \
    --json "docs/results/ms_pixels_2cam_dyn2_$1.json" --trajectories "$R/ms_pixels_2cam_dyn2_$1.pt"
}
row phi3 & row phi2 & wait
row phi1
test -f docs/results/ms_dynamics_pixels_2cam.json || tl evaluate-dynamics --env maniskill \
  --skills torchrl_stl/assets/maniskill/pixel_skills --model "$R/ms_pixel_dyn_2cam" --data "$R/ms_pixel_data_2cam" \
  --episodes 12 --horizon 6 --update-manifest --json docs/results/ms_dynamics_pixels_2cam.json
echo "done"
