# the command that made these results, from the repository root
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high STEPS=12000 STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS=--lr-schedule\ cosine EVAL_ARGS=--videos\ 4 bash sim_pipeline.sh
