# the command that made these results, from the repository root
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=30 STATIC_EPISODES=20 SIZE=60\ 80 CAMERAS=cam_high PARK_ERROR='' PARK_PUSH='' DRIVE_PUSH='' POLICY=act STEPS=3000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS=--qpos-noise\ 0.05 EVAL_ARGS='' EVAL_WORKERS=2 bash sim_pipeline.sh
# (run with PYTHON=.venv/bin/python OUT=runs/main_qn05 RESULTS=results/main_job/main_job_qpos_noise_fp32_cpu: the main job's
# defaults with the qpos noise, and 50 trials instead of 20)
