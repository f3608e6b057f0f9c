#!/usr/bin/env bash
# The paper's Table 2 in sim: ACT, Diffusion Policy and VINN + chunking, each co-trained (static prob 0.5) and
# not (0), on transfer_cube (co-trained with insertion's demonstrations) and open_drawer (with
# transfer_cube's), every run on the same demonstrations of its task and evaluated on the same unseen seeds.
# Each run is sim_pipeline.sh with RESULTS=results/table2/<task>_<policy>_<cotrained|mobile_only>_s<seed>; a run
# whose results.json exists is skipped, so the script can be run again (in another session) to finish the
# table, and the table (results/table2/README.md, tables.py) is rebuilt after every run.
#   bash table2.sh                                  # everything: 10 trainings, 6-7 hours on two CPU cores
#   TASKS=transfer_cube POLICIES=act bash table2.sh # a part of it
# The table also holds the runs of ALSO_RESULTS, made outside this script on the same demonstrations and seeds.
set -euo pipefail
{
cd "$(dirname "$0")"
PY=${PYTHON:-python}
TASKS=${TASKS:-"transfer_cube open_drawer"}
POLICIES=${POLICIES:-"act diffusion vinn"}
STATIC_PROBS=${STATIC_PROBS:-"0.5 0"}
SEED=${SEED:-0}
EPISODES=${EPISODES:-50}               # demonstrations of each task, and of its static task
SIZE=${SIZE:-"120 160"}
CAMERAS=${CAMERAS:-cam_high}
TRIALS=${TRIALS:-50}
STEPS_ACT=${STEPS_ACT:-12000}          # training steps per policy class (VINN's are BYOL steps)
STEPS_DIFFUSION=${STEPS_DIFFUSION:-12000}
STEPS_VINN=${STEPS_VINN:-2000}
# each policy's training flags, those of the measured cells; TRAIN_ARGS, if set, is added after them
ARGS_ACT=${ARGS_ACT-"--backbone-width 32 --dec-layers 1 --qpos-noise 0.05"}
ARGS_DIFFUSION=${ARGS_DIFFUSION-"--backbone-width 32 --prediction sample"}
ARGS_VINN=${ARGS_VINN-"--backbone-width 32"}
# open_drawer's demonstrations (see sim_pipeline.sh): DART, the recipe that did best for ACT (results/, README)
PARK_ERROR=${PARK_ERROR-"0.02 0.08 0.10"}
PARK_PUSH=${PARK_PUSH-}
DRIVE_PUSH=${DRIVE_PUSH-"0.05 0.10 0.15"}
OUT=${OUT:-runs/table2}                # datasets and checkpoints (not in git)
RESULTS_ROOT=${RESULTS_ROOT:-results/table2}
# open_drawer's ACT cells: the 20,000-step recipe of the README's Results (width-32 backbone, one decoder layer,
# qpos noise 0.05), two training seeds, run by sim_pipeline.sh on this script's open_drawer demonstrations
# (the digests in their data.txt) and evaluated on its 50 scene seeds
ALSO_RESULTS=${ALSO_RESULTS-$(for s in 0 1; do for how in cotrain mobile_only; do
    echo "results/table1/open_drawer_${how}_width32_dec1_qpos_noise_20k_fp32_s$s/results.json"; done; done)}

static_task() { if [ "$1" = transfer_cube ]; then echo insertion; else echo transfer_cube; fi; }
steps_of() { case "$1" in act) echo "$STEPS_ACT";; diffusion) echo "$STEPS_DIFFUSION";; *) echo "$STEPS_VINN";; esac; }
args_of() { case "$1" in act) echo "$ARGS_ACT";; diffusion) echo "$ARGS_DIFFUSION";; *) echo "$ARGS_VINN";; esac; }

mkdir -p "$RESULTS_ROOT"
for task in $TASKS; do
    data=$OUT/$task/data   # recorded by the first run of the task, reused by the others
    park_error=$PARK_ERROR park_push=$PARK_PUSH drive_push=$DRIVE_PUSH   # the expert's parking: a mobile task's
    if [ "$task" = transfer_cube ]; then park_error= park_push= drive_push=; fi
    for policy in $POLICIES; do
        for p in $STATIC_PROBS; do
            if [ "$p" = 0 ]; then how=mobile_only; else how=cotrained; fi
            results=$RESULTS_ROOT/${task}_${policy}_${how}_s$SEED
            if [ -f "$results/results.json" ]; then
                echo "skipping $results: done"
                continue
            fi
            if [ "$task/$policy" = open_drawer/act ] && [ -n "$ALSO_RESULTS" ]; then
                echo "skipping open_drawer, act, static prob $p: its cells are ALSO_RESULTS (results/table1)"
                continue
            fi
            reuse=()
            if [ -d "$data/$task" ]; then reuse=(DATA="$data"); fi
            echo "=== $task, $policy, static prob $p, seed $SEED -> $results"
            env "${reuse[@]}" PYTHON="$PY" TASK="$task" STATIC_TASK="$(static_task "$task")" EPISODES="$EPISODES" \
                STATIC_EPISODES="$EPISODES" SIZE="$SIZE" CAMERAS="$CAMERAS" POLICY="$policy" \
                STEPS="$(steps_of "$policy")" TRAIN_ARGS="$(args_of "$policy")${TRAIN_ARGS:+ $TRAIN_ARGS}" \
                STATIC_PROB="$p" SEED="$SEED" TRIALS="$TRIALS" \
                PARK_ERROR="$park_error" PARK_PUSH="$park_push" DRIVE_PUSH="$drive_push" \
                OUT="$OUT/$task/$policy-$how-s$SEED" \
                RESULTS="$results" bash sim_pipeline.sh
            if [ ! -d "$data/$task" ]; then   # keep this run's recording for the task's other runs
                rm -rf "$data" && mv "$OUT/$task/$policy-$how-s$SEED/data" "$data"
            fi
            $PY tables.py "$RESULTS_ROOT" $ALSO_RESULTS --out "$RESULTS_ROOT/README.md" > /dev/null
        done
    done
done
$PY tables.py "$RESULTS_ROOT" $ALSO_RESULTS --out "$RESULTS_ROOT/README.md"
exit
}
