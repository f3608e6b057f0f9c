# the command that made these results, from the repository root. It ran on a branch whose sim_env.PARK_ERROR
# was (0.02, 0.08, 0.10); on this repository the same bound is the PARK_ERROR setting:
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high \
    PARK_ERROR='0.02 0.08 0.10' STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS='' \
    EVAL_ARGS=--videos\ 4 EVAL_WORKERS=1 bash sim_pipeline.sh
