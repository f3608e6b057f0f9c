# the same checkpoint as ../ (made by ../command.sh, OUT=runs/od_park_s0), rolled out in the 50 scenes of its own
# demonstrations (scene seeds 0-49): a diagnosis of overfitting, not a result
python evaluate.py --ckpt runs/od_park_s0/act/policy_last.ckpt --sim --task open_drawer --trials 50 --training-seeds \
    --videos 0 --out runs/od_park_s0/eval_training_seeds
