# the same checkpoint as ../ (made by ../command.sh, OUT=runs/od_park_s0), a query every step, temporally ensembled
python evaluate.py --ckpt runs/od_park_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 --temporal-ensemble \
    --out runs/od_park_s0/eval_te
