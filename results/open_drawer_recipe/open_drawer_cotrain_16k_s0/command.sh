# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/od_drive_s0/data, the recording of ../open_drawer_cotrain_drive_push_s0
# (the same settings); without DATA it records them anew, the same demonstrations
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high \
    PARK_ERROR=0.02\ 0.08\ 0.10 PARK_PUSH='' DRIVE_PUSH=0.05\ 0.10\ 0.15 POLICY=act STEPS=16000 LR_SCHEDULE=cosine \
    STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS='' EVAL_ARGS=--videos\ 4 EVAL_WORKERS=2 OUT=runs/od_long_s0 \
    DATA=runs/od_drive_s0/data bash sim_pipeline.sh
# and the same policy on 50 more unseen scene seeds (more_seeds/):
python evaluate.py --ckpt runs/od_long_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --seed 100050 --workers 2 --out runs/od_long_s0/eval_b
