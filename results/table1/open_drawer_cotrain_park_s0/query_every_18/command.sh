# the same checkpoint as ../ (made by ../command.sh, OUT=runs/od_park_s0), queried twice as often
python evaluate.py --ckpt runs/od_park_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 --query-every 18 \
    --out runs/od_park_s0/eval_q18
