# the same checkpoint as ../ (made by ../command.sh, OUT=runs/od_park_s0), evaluated without the base delay
python evaluate.py --ckpt runs/od_park_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 --base-delay 0 \
    --out runs/od_park_s0/eval_bd0
