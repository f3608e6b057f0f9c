# the commands that made these results, from the repository root: the transfer_cube recipe of
# results/transfer_cube/transfer_cube_act_cpu/ (12,000-step cosine schedule), in bf16 (the default on a CPU with AMX or
# AVX512-BF16) and in fp32, training seeds 0 and 1, each stopped once step 1000's validation is logged;
# policy_last.ckpt is then step 1000's weights
python teleop.py --sim --task transfer_cube --episodes 50 --out data/tc120 --image-size 120 160 --cameras cam_high
for seed in 0 1; do for prec in bf16 fp32; do
  python cotrain.py --mobile data/tc120 --policy act --preset cpu --shared-backbone --precision $prec \
      --steps 12000 --val-every 250 --seed $seed --out runs/tc_${prec}_s$seed --cameras cam_high \
      --lr-schedule cosine &
  pid=$!
  until grep -qs '"step": 1000,.*val_loss' runs/tc_${prec}_s$seed/log.jsonl; do sleep 5; done
  sleep 3; kill $pid; wait $pid
  python evaluate.py --ckpt runs/tc_${prec}_s$seed/policy_last.ckpt --sim --task transfer_cube --trials 50 \
      --workers 2 --out runs/tc_${prec}_s$seed/eval
done; done
