# the command that made these results, from the repository root; the same as sim_pipeline.sh's defaults
# (the README's first command) since they were made these
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=30 STATIC_EPISODES=20 SIZE=60\ 80 CAMERAS=cam_high STEPS=3000 STATIC_PROB=0.5 SEED=0 TRIALS=20 TRAIN_ARGS=--lr-schedule\ cosine EVAL_ARGS='' bash sim_pipeline.sh
