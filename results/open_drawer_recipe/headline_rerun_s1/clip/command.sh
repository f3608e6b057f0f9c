# the command that made docs/clips/open_drawer_act.mp4 (trial_0_seed_100000.mp4, renamed), from the repository root,
# after ../command.sh (with OUT=runs/headline_od) had trained runs/headline_od
python evaluate.py --ckpt runs/headline_od/act/policy_last.ckpt --sim --trials 1 --videos 1 --out runs/headline_od_clip
