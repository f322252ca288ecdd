#!/usr/bin/env bash
# The paper's manipulation experiment (Section IV.B) end to end on PushCubeToZones-v1, from a trained
# push skill to Table-II-style numbers. Each stage skips when its output exists (re-run to resume).
#   experiments/maniskill_tables.sh [SKILL_RUN]     # default SKILL_RUN=runs/push (torchrl-stl train-skills --env maniskill)
#   STAGE=data experiments/maniskill_tables.sh      # only ship skill + dynamics; then run two copies to use 2 cores
# Writes runs/ms_data, runs/ms_dyn, docs/results/maniskill/ms_*.json (the skill, dynamics, plan
# example), docs/results/paper_tables/ms_*.json (the rows), docs/results/case_studies/maniskill_*.png, and ships
# the skill and the dynamics to torchrl_stl/assets/maniskill/ (with their manifests).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=1 MS_SKIP_ASSET_DOWNLOAD_PROMPT=1
RUN=${1:-runs/push}
A=torchrl_stl/assets/maniskill
OUT=docs/results/maniskill  # the skill, dynamics and plan example; the rows: ROWS
ROWS=docs/results/paper_tables
EP=${EPISODES:-100}
TR=${TRANSITIONS:-2400}
mkdir -p "$OUT" "$ROWS" "$A" docs/results/case_studies
cli() { $PY -m torchrl_stl "$@"; }
if [ ! -f "$A/skills/skills.pt" ]; then
  echo "== ship the push skill from $RUN"
  rm -rf "$A/skills.tmp" && cp -r "$RUN/skills" "$A/skills.tmp"
  cli evaluate-skills --skills "$A/skills.tmp" --episodes "$EP" --update-manifest --json "$OUT/ms_skills.json"
  mv "$A/skills.tmp" "$A/skills"
fi
[ -f runs/ms_data/meta.json ] || { echo "== collect"; cli collect --env maniskill --out runs/ms_data --transitions "$TR" --horizon 6; }
if [ ! -f "$A/dynamics/dynamics.pt" ]; then
  echo "== dynamics"
  [ -f runs/ms_dyn/manifest.json ] || cli train-dynamics --data runs/ms_data --out runs/ms_dyn --hidden 256,256
  cli evaluate-dynamics --env maniskill --model runs/ms_dyn --data runs/ms_data --episodes 60 --horizon 6 \
      --update-manifest --json "$OUT/ms_dynamics.json"
  rm -rf "$A/dynamics" && cp -r runs/ms_dyn "$A/dynamics"
fi
run() {  # one evaluation row; a .tmp marks a row in progress, so two copies of this script can share the rows
  local name=$1; shift
  [ -f "$ROWS/$name.json" ] && { echo "skip $name (exists)"; return; }
  [ -f "$ROWS/$name.json.tmp" ] && { echo "skip $name (in progress elsewhere; delete a stale .tmp)"; return; }
  echo "== $name"; touch "$ROWS/$name.json.tmp"
  # --paper: these rows predate the default setting (sticky candidates, switch tie-break)
  if cli evaluate --env maniskill --paper --episodes "$EP" "$@" --json "$ROWS/$name.json.tmp"; then
    mv "$ROWS/$name.json.tmp" "$ROWS/$name.json"
  else rm -f "$ROWS/$name.json.tmp"; return 1; fi
}
[ "${STAGE:-all}" = data ] && exit 0  # STAGE=data: stop once the assets are shipped
for t in phi1 phi2 phi3; do
  run "ms_stlsp_rs_${t}" --task $t --planner rs --candidates 10000
  run "ms_cem_closed_${t}" --task $t --planner cem --candidates 4000 --closed-loop
  run "ms_exhaustive_closed_${t}" --task $t --planner exhaustive --closed-loop
done
for t in phi1 phi2; do  # the paper's avoid threshold 0.2 (violated at most starts here; see docs/RESULTS.md)
  run "ms_stlsp_rs_${t}_ea0.2" --task $t --planner rs --candidates 10000 --eps-avoid 0.2
done
[ -f docs/results/case_studies/maniskill_phi2.png ] || cli plan --env maniskill --closed-loop --seed 3 \
    "F[0,3] (red > 0.9) & F[3,6] (blue > 0.9) & G[0,6] (green < 0.7)" \
    --plot docs/results/case_studies/maniskill_phi2.png --render docs/results/case_studies/maniskill_phi2_render.png \
    --json "$OUT/ms_plan_example.json"
