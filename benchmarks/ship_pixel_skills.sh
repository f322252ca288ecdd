#!/bin/bash
# Waits for the distillation in runs/pixel_skills_v5 to finish (start or resume it with
#   OMP_NUM_THREADS=2 torchrl-stl -v distill-pixels --config configs/maniskill_pixels.json --out runs/pixel_skills_v5 [--resume]
# ), evaluates its skills on 100 placements per colour (the state skills' protocol: 50 steps, avoid
# probability 0.5), and ships them as the pixel_skills asset (a commit) if every colour reaches 0.9.
# Run from the repository root: benchmarks/ship_pixel_skills.sh
while pgrep -f "distill-pixels --config configs/maniskill_pixels.json --out runs/pixel_skills_v5" > /dev/null; do sleep 10; done
test -f runs/pixel_skills_v5/skills/manifest.json || { echo "no skills"; exit 1; }
OMP_NUM_THREADS=2 .venv/bin/torchrl-stl evaluate-skills --obs pixels --skills runs/pixel_skills_v5/skills --episodes 100 \
  --avoid-prob 0.5 --max-steps 50 --json docs/results/ms_eval_pixel_skills.json --update-manifest || exit 1
.venv/bin/python - <<'PY' || { echo "below 0.9 for some colour: not shipped"; exit 1; }
import json, sys
r = json.load(open("docs/results/ms_eval_pixel_skills.json"))["skills"]
print({k: v["success_rate"] for k, v in r.items()})
sys.exit(0 if all(v["success_rate"] >= 0.9 and v["episodes"] >= 100 for v in r.values()) else 1)
PY
rm -rf torchrl_stl/assets/maniskill/pixel_skills
cp -r runs/pixel_skills_v5/skills torchrl_stl/assets/maniskill/pixel_skills
git add torchrl_stl/assets/maniskill/pixel_skills docs/results/ms_eval_pixel_skills.json
git commit -qm "Ship the pixel push skills (distill-pixels v5, configs/maniskill_pixels.json): scene head with keypoints; evaluate-skills --obs pixels on 100 placements per colour in the manifest" && echo shipped
