#!/usr/bin/env bash
# Issue 16: evaluate --workers 2 against --workers 1 on the same seeds (ZoneEnv and ManiSkill), and
# train-skills --collector ray against the single-process collector (short runs). Writes
# docs/results/scale/scaling_*.json and prints the wall times; run it on an otherwise idle machine.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 MS_SKIP_ASSET_DOWNLOAD_PROMPT=1
CLI=${CLI:-.venv/bin/torchrl-stl}
mkdir -p docs/results
run() { local name=$1; shift; local t0=$(date +%s.%N); "$@" > /dev/null 2>&1; local t1=$(date +%s.%N);
        printf '%s %.1f s\n' "$name" "$(echo "$t1 - $t0" | bc)"; }
run "zones phi2 100 episodes, batch 10, workers 1" $CLI evaluate --task phi2 --episodes 100 --batch 10 --json docs/results/scale/scaling_zones_w1.json
run "zones phi2 100 episodes, batch 10, workers 2" $CLI evaluate --task phi2 --episodes 100 --batch 10 --workers 2 --json docs/results/scale/scaling_zones_w2.json
run "maniskill phi1 20 episodes, workers 1" $CLI evaluate --env maniskill --task phi1 --episodes 20 --json docs/results/scale/scaling_ms_w1.json
run "maniskill phi1 20 episodes, workers 2" $CLI evaluate --env maniskill --task phi1 --episodes 20 --workers 2 --json docs/results/scale/scaling_ms_w2.json
run "maniskill phi1 100 episodes, workers 1" $CLI evaluate --env maniskill --task phi1 --episodes 100 --json docs/results/scale/scaling_ms100_w1.json
run "maniskill phi1 100 episodes, workers 2" $CLI evaluate --env maniskill --task phi1 --episodes 100 --workers 2 --json docs/results/scale/scaling_ms100_w2.json
.venv/bin/python - <<'PY'
import json
for a, b in (("zones_w1", "zones_w2"), ("ms_w1", "ms_w2"), ("ms100_w1", "ms100_w2")):
    x, y = (json.load(open(f"docs/results/scale/scaling_{n}.json")) for n in (a, b))
    drop = lambda d: {k: v for k, v in d.items() if k not in ("wall_s", "planning_time_s_per_episode")}
    print(a, b, "equal:", drop(x) == drop(y), "recipe wall", round(x["wall_s"], 1), round(y["wall_s"], 1))
PY
