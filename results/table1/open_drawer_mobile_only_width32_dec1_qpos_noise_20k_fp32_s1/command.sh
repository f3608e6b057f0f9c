# the command that made these results, from the repository root
# demonstrations reused from DATA=runs/od_w32_qn05/data (a recording with the same settings); without DATA it records them
TASK=open_drawer STATIC_TASK=transfer_cube EPISODES=50 STATIC_EPISODES=50 SIZE=120\ 160 CAMERAS=cam_high PARK_ERROR=0.02\ 0.08\ 0.10 PARK_PUSH='' DRIVE_PUSH=0.05\ 0.10\ 0.15 POLICY=act STEPS=20000 LR_SCHEDULE=cosine STATIC_PROB=0 SEED=1 TRIALS=50 TRAIN_ARGS=--backbone-width\ 32\ --dec-layers\ 1\ --qpos-noise\ 0.05 EVAL_ARGS=--videos\ 4 EVAL_WORKERS=2 bash sim_pipeline.sh
# (run with PYTHON=.venv/bin/python OUT=runs/od_w32_d1_20k_mo_s1 DATA=runs/od_w32_qn05/data
#  RESULTS=results/table1/open_drawer_mobile_only_width32_dec1_qpos_noise_20k_fp32_s1; the session ended at step 14,250,
#  and the training went on from its policy_last.ckpt in the next one, with the same settings:)
python cotrain.py --mobile runs/od_w32_qn05/data/open_drawer --static runs/od_w32_qn05/data/static --static-prob 0 \
    --policy act --preset cpu --shared-backbone --cameras cam_high --steps 20000 --lr-schedule cosine \
    --val-every 250 --seed 1 --out runs/od_w32_d1_20k_mo_s1/act --backbone-width 32 --dec-layers 1 \
    --qpos-noise 0.05 --resume
python evaluate.py --ckpt runs/od_w32_d1_20k_mo_s1/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --workers 2 --out runs/od_w32_d1_20k_mo_s1/eval --videos 4
# and the same policy on 50 more unseen scene seeds (more_seeds/):
python evaluate.py --ckpt runs/od_w32_d1_20k_mo_s1/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --seed 100050 --workers 2 --out runs/od_w32_d1_20k_mo_s1/eval_b
# paired by scene seed with the other three policies of Table 1 on this recipe (README.md):
python analysis.py paired \
    results/table1/open_drawer_cotrain_width32_dec1_qpos_noise_20k_fp32_s0 \
    results/table1/open_drawer_cotrain_width32_dec1_qpos_noise_20k_fp32_s1 \
    results/table1/open_drawer_mobile_only_width32_dec1_qpos_noise_20k_fp32_s0 \
    results/table1/open_drawer_mobile_only_width32_dec1_qpos_noise_20k_fp32_s1
