# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/od_park_s0/data (a recording with the same settings); without DATA it records them
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=1 TRIALS=50 TRAIN_ARGS='' EVAL_ARGS=--videos\ 4 bash sim_pipeline.sh
