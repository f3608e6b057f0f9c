# the commands that made these results, from the repository root, on the 50 transfer_cube demonstrations
# that table2.sh records (runs/table2/transfer_cube/data: TASKS=transfer_cube bash table2.sh records them first)
for pred in epsilon sample; do
  python cotrain.py --mobile runs/table2/transfer_cube/data/transfer_cube --policy diffusion --preset cpu \
    --shared-backbone --cameras cam_high --steps 3000 --lr-schedule cosine --val-every 250 --seed 0 \
    --backbone-width 32 --prediction $pred --out runs/ab/$pred
done
python chunk_error.py runs/ab/epsilon/policy_last.ckpt runs/ab/sample/policy_last.ckpt --out results/diffusion_prediction_ab/chunk_error.json
