# the command that made these results, from the repository root
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=60\ 80 CAMERAS=cam_high\ cam_left_wrist\ cam_right_wrist STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS='' EVAL_ARGS=--videos\ 4 bash sim_pipeline.sh
