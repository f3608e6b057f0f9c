# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/table2/transfer_cube/data (a recording with the same settings); without DATA it records them
TASK=transfer_cube STATIC_TASK=insertion EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR='' PARK_PUSH='' DRIVE_PUSH='' POLICY=act STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0 SEED=0 TRIALS=50 TRAIN_ARGS=--backbone-width\ 32\ --dec-layers\ 1\ --qpos-noise\ 0.05 EVAL_ARGS='' EVAL_WORKERS=2 bash sim_pipeline.sh
# (this is one cell of table2.sh, run as
#  TASKS=transfer_cube POLICIES=act STATIC_PROBS=0 TRAIN_ARGS='--backbone-width 32 --dec-layers 1 --qpos-noise 0.05' PYTHON=.venv/bin/python bash table2.sh
#  after the co-trained cell, which recorded the demonstrations)
