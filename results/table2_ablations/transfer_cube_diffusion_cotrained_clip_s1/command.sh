# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/table2/transfer_cube/data (a recording with the same settings); without DATA it records them
TASK=transfer_cube STATIC_TASK=insertion EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR='' PARK_PUSH='' DRIVE_PUSH='' POLICY=diffusion STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=1 TRIALS=50 TRAIN_ARGS=--backbone-width\ 32\ --prediction\ sample\ --static-range\ clip EVAL_ARGS='' EVAL_WORKERS=2 bash sim_pipeline.sh
# (run with PYTHON=.venv/bin/python DATA=runs/table2/transfer_cube/data OUT=runs/ablations/tc_diff_co_clip_s1
#  RESULTS=results/table2_ablations/transfer_cube_diffusion_cotrained_clip_s1: the clip ablation of
#  ../transfer_cube_diffusion_cotrained_clip_s0 with training seed 1)
