# The one command that reproduces these results, from the repository root (about 8 minutes of collection,
# 60 of training and 6 of evaluation on two CPU cores):
TASK=transfer_cube STATIC_TASK='' EPISODES=50 SIZE='120 160' STEPS=12000 SEED=0 TRIALS=50 \
    TRAIN_ARGS='--cameras cam_high --lr-schedule cosine' EVAL_ARGS='--videos 4' bash sim_pipeline.sh
# These results were made by its three steps run one by one, with the same settings:
#   python teleop.py --sim --task transfer_cube --episodes 50 --out data/tc120 --image-size 120 160
#   python cotrain.py --mobile data/tc120 --policy act --preset cpu --shared-backbone --bf16 --steps 12000 \
#       --val-every 250 --seed 0 --out runs/tc120_long --cameras cam_high --lr-schedule cosine
#   python evaluate.py --ckpt runs/tc120_long/policy_last.ckpt --sim --task transfer_cube --trials 50 --videos 4
