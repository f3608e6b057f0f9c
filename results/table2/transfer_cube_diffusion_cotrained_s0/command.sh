# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/table2/transfer_cube/data (a recording with the same settings); without DATA it records them
TASK=transfer_cube STATIC_TASK=insertion EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR='' PARK_PUSH='' DRIVE_PUSH='' POLICY=diffusion STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS=--backbone-width\ 32\ --prediction\ sample EVAL_ARGS='' EVAL_WORKERS=2 bash sim_pipeline.sh
# (this is one cell of table2.sh, run as
#  TASKS=transfer_cube POLICIES=diffusion STATIC_PROBS='0.5 0' TRAIN_ARGS='--backbone-width 32 --prediction sample' PYTHON=.venv/bin/python bash table2.sh
#  on the transfer_cube and insertion demonstrations recorded by the task's first cell)
