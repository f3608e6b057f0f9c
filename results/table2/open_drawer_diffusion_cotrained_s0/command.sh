# the command that made these results, from the repository root
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR=0.02\ 0.08\ 0.10 PARK_PUSH='' DRIVE_PUSH=0.05\ 0.10\ 0.15 POLICY=diffusion STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS=--backbone-width\ 32\ --prediction\ sample EVAL_ARGS='' EVAL_WORKERS=2 bash sim_pipeline.sh
# (this is the first open_drawer cell of table2.sh, run as
#  TASKS=open_drawer POLICIES=diffusion STATIC_PROBS='0.5 0' TRAIN_ARGS='--backbone-width 32 --prediction sample' PYTHON=.venv/bin/python bash table2.sh
#  which recorded the open_drawer and transfer_cube demonstrations, the same digests as the VINN cells' data.txt)
# chunk_error.json (this cell ran before sim_pipeline.sh wrote it):
#  python chunk_error.py runs/table2/open_drawer/diffusion-cotrained-s0/diffusion/policy_last.ckpt --data runs/table2/open_drawer/data/open_drawer --out results/table2/open_drawer_diffusion_cotrained_s0/chunk_error.json
