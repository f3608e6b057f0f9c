# the wide-parking policy on 50 more unseen scene seeds, evaluated with this repository's evaluate.py
python evaluate.py --ckpt runs/od_wide_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 \
    --seed 100050 --workers 2 --out runs/od_wide_s0/eval_b
# Its parking line measures the stops against this repository's default bound (3 cm, 5 cm, 0.07 rad): the
# checkpoint, trained on a branch where the wide bound was the default, does not carry the bound its
# demonstrations had (3 cm, 9 cm, 0.11 rad), so read its "inside" counts with that in mind.
