# the command that made these results, from the repository root
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high \
    PARK_ERROR=0.02\ 0.08\ 0.10 DRIVE_PUSH=0.05\ 0.10\ 0.15 POLICY=act STEPS=12000 LR_SCHEDULE=cosine \
    STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS='' EVAL_ARGS=--videos\ 4 EVAL_WORKERS=2 OUT=runs/od_drive_s0 \
    bash sim_pipeline.sh
# and the same policy on 50 more unseen scene seeds (more_seeds/):
python evaluate.py --ckpt runs/od_drive_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --seed 100050 --workers 2 --out runs/od_drive_s0/eval_b
