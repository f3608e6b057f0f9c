# the command that made docs/clips/transfer_cube_act.mp4 (trial_0_seed_100000.mp4, renamed), from the repository root,
# after ../command.sh (with OUT=runs/headline_tc) had trained runs/headline_tc
python evaluate.py --ckpt runs/headline_tc/act/policy_last.ckpt --sim --trials 2 --videos 2 --out runs/headline_clip
