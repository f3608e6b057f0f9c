# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/od_w32_qn05/data (a recording with the same settings); without DATA it records them
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR=0.02\ 0.08\ 0.10 PARK_PUSH='' DRIVE_PUSH=0.05\ 0.10\ 0.15 POLICY=act STEPS=10000 LR_SCHEDULE=cosine STATIC_PROB=0.5 SEED=0 TRIALS=50 TRAIN_ARGS=--backbone-width\ 48\ --qpos-noise\ 0.05 EVAL_ARGS=--videos\ 4 EVAL_WORKERS=2 bash sim_pipeline.sh
# (run with PYTHON=.venv/bin/python DATA=runs/od_w32_qn05/data OUT=runs/od_w48_qn05 RESULTS=results/open_drawer_recipe/open_drawer_cotrain_width48_qpos_noise_fp32_s0)
# and the same policy on 50 more unseen scene seeds (more_seeds/):
python evaluate.py --ckpt runs/od_w48_qn05/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --seed 100050 --workers 2 --out runs/od_w48_qn05/eval_b
# in the scenes of its own demonstrations (training_seeds/, a diagnosis):
python evaluate.py --ckpt runs/od_w48_qn05/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --training-seeds --workers 2 --out runs/od_w48_qn05/eval_train
# executed without the base delay (base_delay_0/) and with temporal ensembling (temporal_ensemble/):
python evaluate.py --ckpt runs/od_w48_qn05/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --base-delay 0 --workers 2 --out runs/od_w48_qn05/eval_d0
python evaluate.py --ckpt runs/od_w48_qn05/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --temporal-ensemble --workers 2 --out runs/od_w48_qn05/eval_te
# the parking against each scene's layout (the table in README.md), from the committed results.json files:
d=results/open_drawer_recipe/open_drawer_cotrain_width48_qpos_noise_fp32_s0
python analysis.py park-vs-scene $d/results.json $d/more_seeds/results.json $d/training_seeds/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_width32_fp32_s0/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_width32_qpos_noise_fp32_s0/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_width32_qpos_noise_fp32_s0/more_seeds/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_width32_fp32_s0/more_seeds/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_drive_push_s0/results.json results/open_drawer_recipe/open_drawer_cotrain_drive_push_s0/more_seeds/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_16k_s0/results.json results/open_drawer_recipe/open_drawer_cotrain_16k_s0/more_seeds/results.json \
    results/open_drawer_recipe/open_drawer_cotrain_wide_park_s0/results.json results/open_drawer_recipe/open_drawer_cotrain_wide_park_s0/more_seeds/results.json \
    results/table1/open_drawer_mobile_only_s1/results.json
