# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/table2/open_drawer/data (a recording with the same settings); without DATA it records them
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR=0.02\ 0.08\ 0.10 PARK_PUSH='' DRIVE_PUSH=0.05\ 0.10\ 0.15 POLICY=diffusion STEPS=12000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS=--backbone-width\ 32\ --prediction\ sample\ --static-range\ clip EVAL_ARGS='' EVAL_WORKERS=2 bash sim_pipeline.sh
# (run with PYTHON=.venv/bin/python DATA=runs/table2/open_drawer/data OUT=runs/ablations/od_diff_co_clip
#  RESULTS=results/table2_ablations/open_drawer_diffusion_cotrained_clip_s0: Table 2's open_drawer
#  Diffusion co-trained cell with --static-range clip added, on the demonstrations table2.sh recorded)
