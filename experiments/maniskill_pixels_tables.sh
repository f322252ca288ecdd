#!/bin/bash
# The ManiSkill pipeline from pixels, after the pixel skills (torchrl_stl/assets/maniskill/pixel_skills):
# VFS transitions from pixels, the VFS dynamics trained on them, the paper's phi1-3 rows (100 episodes
# each, ground-truth task success on the physical traces), then the dynamics' held-out evaluation.
# Run from the repository root: experiments/maniskill_pixels_tables.sh [RUNS]  (RUNS: run folders, default runs)
# Every step is resumable or short: after a kill, run it again (collect resumes; finished rows are kept).
# Costs here (2 cores, lavapipe rendering): collection about 52 min, each row about 26 min.
set -e
PY=${PY:-.venv/bin/python}
R=${1:-runs}
tl() { OMP_NUM_THREADS=2 "$PY" -m torchrl_stl "$@"; }
# a collection started by hand into the same folder: wait for it (the folder is locked while it runs)
while pgrep -f "collect --obs pixels --out $R/ms_pixel_data" > /dev/null; do sleep 20; done
tl -v collect --obs pixels --out "$R/ms_pixel_data" --transitions 1200 --horizon 6 --resume
test -f "$R/ms_pixel_dyn/manifest.json" || tl train-dynamics --data "$R/ms_pixel_data" --out "$R/ms_pixel_dyn" --hidden 256,256
for t in phi1 phi2 phi3; do
  test -f "docs/results/pixels/ms_pixels_$t.json" && continue
  tl evaluate --obs pixels --dynamics "$R/ms_pixel_dyn" --task "$t" --episodes 100 \
    --json "docs/results/pixels/ms_pixels_$t.json" --trajectories "$R/ms_pixels_$t.pt"
done
test -f docs/results/pixels/ms_dynamics_pixels.json || tl evaluate-dynamics --env maniskill \
  --skills torchrl_stl/assets/maniskill/pixel_skills --model "$R/ms_pixel_dyn" --data "$R/ms_pixel_data" \
  --episodes 20 --horizon 6 --update-manifest --json docs/results/pixels/ms_dynamics_pixels.json
echo "done"
