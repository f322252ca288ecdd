#!/bin/bash
# Ships pixel skills as the pixel_skills asset: evaluates them on 100 placements per colour (the state
# skills' protocol: 50 steps, avoid probability 0.5; written into their manifest) and, if every colour
# reaches 0.9, replaces torchrl_stl/assets/maniskill/pixel_skills with them (a commit).
# Run from the repository root:
#   experiments/ship_pixel_skills.sh SKILLS_DIR [EVAL_JSON]
# e.g. the one-camera skills of run v5 (OMP_NUM_THREADS=2 torchrl-stl -v distill-pixels --config
# configs/maniskill_pixels.json --out runs/pixel_skills_v5):  experiments/ship_pixel_skills.sh runs/pixel_skills_v5/skills
SRC=${1:?usage: experiments/ship_pixel_skills.sh SKILLS_DIR [EVAL_JSON]}
OUT=${2:-docs/results/pixels/ms_eval_pixel_skills.json}
test -f "$SRC/manifest.json" || { echo "error: no skills in $SRC" >&2; exit 2; }
OMP_NUM_THREADS=2 .venv/bin/torchrl-stl evaluate-skills --obs pixels --skills "$SRC" --episodes 100 \
  --avoid-prob 0.5 --max-steps 50 --json "$OUT" --update-manifest || exit 1
.venv/bin/python - "$OUT" <<'PY' || { echo "below 0.9 for some colour: not shipped"; exit 1; }
import json, sys
r = json.load(open(sys.argv[1]))["skills"]
print({k: v["success_rate"] for k, v in r.items()})
sys.exit(0 if all(v["success_rate"] >= 0.9 and v["episodes"] >= 100 for v in r.values()) else 1)
PY
rm -rf torchrl_stl/assets/maniskill/pixel_skills
cp -r "$SRC" torchrl_stl/assets/maniskill/pixel_skills
git add torchrl_stl/assets/maniskill/pixel_skills "$OUT"
git commit -qm "Ship the pixel push skills from $SRC (evaluate-skills --obs pixels on 100 placements per colour in the manifest)" && echo shipped
