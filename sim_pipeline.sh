#!/usr/bin/env bash
# A whole experiment in sim, end to end on a CPU: record demonstrations of a task (and of a static task to
# co-train with), train a policy on them (ACT unless POLICY says otherwise), evaluate it on unseen scenes and
# print the per-sub-task success table.
# The defaults are the main job: a mobile task co-trained with static data, sized for two CPU cores. Every
# setting can be changed from outside, e.g. a static task alone, or another budget:
#   TASK=transfer_cube STATIC_TASK= EPISODES=50 STEPS=12000 TRIALS=50 bash sim_pipeline.sh
# With RESULTS=DIR the evaluation's results.md/json, the offline chunk error, the training log and curve, the
# phase times, the data's summary and digest (data.txt) and this command are copied to DIR (the results/
# folder the README cites); datasets and checkpoints stay in OUT.
set -euo pipefail
# one block, so bash has read all of it before it runs any: editing this file mid-run cannot break the run
{
cd "$(dirname "$0")"
PY=${PYTHON:-python}
TASK=${TASK:-open_drawer}            # the task the policy learns (a mobile one for co-training)
STATIC_TASK=${STATIC_TASK-transfer_cube}  # static task to co-train with; empty: no static data
EPISODES=${EPISODES:-30}             # demonstrations of TASK (scene seeds 0..)
STATIC_EPISODES=${STATIC_EPISODES:-20}
SIZE=${SIZE:-"60 80"}                # camera resolution: rendering and the backbone dominate the cost
CAMERAS=${CAMERAS:-cam_high}         # cameras recorded and seen, e.g. "cam_high cam_left_wrist cam_right_wrist"
PARK_ERROR=${PARK_ERROR:-}           # a mobile TASK's expert parks off its goal by up to this (m along, m across,
                                     # rad), e.g. "0.02 0.08 0.10"; empty: sim_env.PARK_ERROR
PARK_PUSH=${PARK_PUSH:-}             # then a push moves the parked base by up to this, left out of the base
                                     # labels (teleop.py --park-push), e.g. "0.02 0.08 0.10"; empty: no push
DRIVE_PUSH=${DRIVE_PUSH:-}           # on its way the base is pushed off now and then by up to this each time and
                                     # the expert steers back, DART-style (teleop.py --drive-push), e.g.
                                     # "0.05 0.10 0.15"; empty: no pushes
POLICY=${POLICY:-act}                # act, diffusion or vinn (cotrain.py --policy)
STEPS=${STEPS:-3000}                 # training steps
LR_SCHEDULE=${LR_SCHEDULE:-cosine}   # constant or cosine (warm-up, then decay to zero by the last step)
STATIC_PROB=${STATIC_PROB:-0.5}      # 0 turns co-training off
SEED=${SEED:-0}                      # training seed (weights, split, samples)
TRIALS=${TRIALS:-20}                 # evaluation trials, on scene seeds no demonstration used
TRAIN_ARGS=${TRAIN_ARGS:-}           # more cotrain.py flags
EVAL_ARGS=${EVAL_ARGS:-}             # more evaluate.py flags
EVAL_WORKERS=${EVAL_WORKERS:-2}      # trials run in this many processes at once (the same outcomes as one)
OUT=${OUT:-runs/sim_pipeline}        # everything this script makes goes here, anew each run: a folder it made
                                     # before is emptied, any other non-empty one refused
DATA=${DATA:-}                       # reuse the demonstrations of an earlier run (its OUT/data) instead of
                                     # recording them: for training seeds or ablations on the same data
RESULTS=${RESULTS:-}                 # if set: where the results are copied

MARK=.made_by_sim_pipeline           # in OUT: the folder is this script's to empty
if [ -d "$OUT" ] && [ -n "$(ls -A "$OUT")" ] && [ ! -f "$OUT/$MARK" ]; then
    echo "error: OUT=$OUT holds files this script did not make; it empties OUT on every run: give another OUT" >&2
    exit 2
fi
data_given=$DATA
if [ -n "$DATA" ]; then
    DATA=$(cd "$DATA" 2>/dev/null && pwd) || { echo "error: DATA=$data_given: no such folder" >&2; exit 2; }
    out_abs=$(mkdir -p "$OUT" && cd "$OUT" && pwd)
    case "$DATA/" in "$out_abs"/*)
        echo "error: DATA=$data_given lies inside OUT=$OUT, which each run empties: give the new run another OUT" >&2
        exit 2;;
    esac
    check() {  # folder, episodes expected: the results must say what they were trained on
        local n
        n=$(find "$DATA/$1" -maxdepth 1 -name '*.hdf5' 2>/dev/null | wc -l || true)
        if [ "$n" -ne "$2" ]; then
            echo "error: DATA=$data_given: expected $2 episodes in $1/, found $n" >&2
            exit 2
        fi
    }
    check "$TASK" "$EPISODES"
    if [ -n "$STATIC_TASK" ]; then check static "$STATIC_EPISODES"; fi
    # the settings the reused demonstrations were recorded with, for command.sh (not this script's defaults)
    eval "$($PY - "$DATA/$TASK" <<'PY'
import shlex, sys
from episodes import Episode, find_episodes
with Episode(find_episodes(sys.argv[1])[0]) as ep:
    attrs, size, cams = ep.attrs, ep.image_shape[:2], ep.camera_names
print(f"SIZE={shlex.quote(' '.join(map(str, size)))} CAMERAS={shlex.quote(' '.join(cams))}")
for var, key in (("PARK_ERROR", "park_error"), ("PARK_PUSH", "park_push"), ("DRIVE_PUSH", "drive_push")):
    if key in attrs and any(float(v) for v in attrs[key]):
        print(f"{var}={shlex.quote(' '.join(f'{float(v):g}' for v in attrs[key]))}")
PY
)"
fi
rm -rf "$OUT"
mkdir -p "$OUT"
touch "$OUT/$MARK"
echo "sim_pipeline: everything goes to $OUT${RESULTS:+, the results also to $RESULTS}" >&2
data=${DATA:-$OUT/data}
t0=$(date +%s)
if [ -z "$DATA" ]; then
    # shellcheck disable=SC2086
    $PY teleop.py --sim --task "$TASK" --episodes "$EPISODES" --out "$data/$TASK" --image-size $SIZE \
        --cameras $CAMERAS ${PARK_ERROR:+--park-error $PARK_ERROR} ${PARK_PUSH:+--park-push $PARK_PUSH} \
        ${DRIVE_PUSH:+--drive-push $DRIVE_PUSH}
    if [ -n "$STATIC_TASK" ]; then
        # shellcheck disable=SC2086
        $PY teleop.py --sim --task "$STATIC_TASK" --episodes "$STATIC_EPISODES" --out "$data/static" \
            --image-size $SIZE --cameras $CAMERAS
    fi
fi
static=()
if [ -n "$STATIC_TASK" ]; then static=(--static "$data/static" --static-prob "$STATIC_PROB"); fi
t1=$(date +%s)
# shellcheck disable=SC2086
$PY cotrain.py --mobile "$data/$TASK" "${static[@]}" --policy "$POLICY" --preset cpu --shared-backbone \
    --cameras $CAMERAS \
    --steps "$STEPS" --lr-schedule "$LR_SCHEDULE" --val-every 250 --seed "$SEED" --out "$OUT/$POLICY" $TRAIN_ARGS
t2=$(date +%s)
# shellcheck disable=SC2086
$PY evaluate.py --ckpt "$OUT/$POLICY/policy_last.ckpt" --sim --task "$TASK" --trials "$TRIALS" \
    --workers "$EVAL_WORKERS" \
    --out "$OUT/eval" $EVAL_ARGS
t3=$(date +%s)
collect_s=$((t1 - t0))
if [ -n "$DATA" ]; then collect_s=null; fi   # nothing was recorded: no collection time to report
printf '{"collect_s": %s, "train_s": %d, "evaluate_s": %d}\n' "$collect_s" $((t2 - t1)) $((t3 - t2)) > "$OUT/times.json"
echo "collect $(((t1 - t0) / 60)) min, train $(((t2 - t1) / 60)) min, evaluate $(((t3 - t2) / 60)) min"
# offline, the fit: its chunks against the demonstrated next actions on the episodes training held out
# (chunk_error.py; none when --train-ratio 1 held none out)
$PY chunk_error.py "$OUT/$POLICY/policy_last.ckpt" --out "$OUT/eval/chunk_error.json" \
    || echo "no chunk error: see the message above" >&2

if [ -n "$RESULTS" ]; then
    mkdir -p "$RESULTS"
    cp "$OUT/eval/results.md" "$OUT/eval/results.json" "$OUT/$POLICY/curves.png" "$OUT/times.json" "$RESULTS/"
    if [ -f "$OUT/eval/chunk_error.json" ]; then cp "$OUT/eval/chunk_error.json" "$RESULTS/"; fi
    # what it was trained on: episodes, lengths, action ranges and a digest of the data, which a re-recording
    # (or DATA reused) must match; folders named relative to the data folder
    $PY episodes.py info "$data/$TASK" ${STATIC_TASK:+"$data/static"} | sed "s|^$data/||" > "$RESULTS/data.txt"
    # the training log, every 50th step and every validation: the curve without megabytes of rows
    $PY -c 'import json, sys
for line in open(sys.argv[1]):
    r = json.loads(line)
    if r["step"] % 50 == 0 or "val_loss" in r:
        print(line, end="")' "$OUT/$POLICY/log.jsonl" > "$RESULTS/log.jsonl"
    {
        echo "# the command that made these results, from the repository root"
        if [ -n "$DATA" ]; then
            echo "# demonstrations reused from DATA=$data_given (a recording with the same settings); without DATA it records them"
        fi
        for v in TASK STATIC_TASK EPISODES STATIC_EPISODES SIZE CAMERAS PARK_ERROR PARK_PUSH DRIVE_PUSH POLICY STEPS LR_SCHEDULE \
                 STATIC_PROB SEED TRIALS TRAIN_ARGS EVAL_ARGS EVAL_WORKERS; do
            printf '%s=%q ' "$v" "${!v}"
        done
        echo "bash sim_pipeline.sh"
    } > "$RESULTS/command.sh"
    echo "results copied to $RESULTS"
fi
exit
}
