#!/usr/bin/env bash
# The main job in sim, end to end on a CPU: record demonstrations of a mobile task and of a static
# (co-training) task, co-train ACT on both, then evaluate it on unseen scenes and print the success table.
# Sized to finish in about a quarter of an hour on two CPU cores; every setting can be changed from outside:
#   TASK=mobile_handover EPISODES=30 STEPS=5000 bash sim_pipeline.sh
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python}
TASK=${TASK:-open_drawer}            # the mobile task
STATIC_TASK=${STATIC_TASK:-transfer_cube}
EPISODES=${EPISODES:-20}             # mobile demonstrations
STATIC_EPISODES=${STATIC_EPISODES:-10}
SIZE=${SIZE:-"60 80"}                # camera resolution: rendering and the backbone dominate the cost
STEPS=${STEPS:-1500}                 # training steps
STATIC_PROB=${STATIC_PROB:-0.5}      # 0 turns co-training off
TRIALS=${TRIALS:-10}
OUT=${OUT:-runs/sim_pipeline}        # everything this script makes goes here, anew each run

rm -rf "$OUT"
$PY teleop.py --sim --task "$TASK" --episodes "$EPISODES" --out "$OUT/data/$TASK" --image-size $SIZE
$PY teleop.py --sim --task "$STATIC_TASK" --episodes "$STATIC_EPISODES" --out "$OUT/data/static" --image-size $SIZE
$PY cotrain.py --mobile "$OUT/data/$TASK" --static "$OUT/data/static" --static-prob "$STATIC_PROB" \
    --policy act --preset cpu --shared-backbone --bf16 --steps "$STEPS" --val-every 250 --out "$OUT/act"
$PY evaluate.py --ckpt "$OUT/act/policy_best.ckpt" --sim --task "$TASK" --trials "$TRIALS"
