# the commands that made these results, from the repository root. The demonstrations are those of the README's
# two headline reruns (../transfer_cube/headline_rerun: 50 transfer_cube episodes at 120x160, cam_high;
# ../open_drawer_recipe/headline_rerun_s1: 50 open_drawer DART episodes), recorded by their command.sh with
# OUT=runs/headline_tc and OUT=runs/headline_od
python evaluate.py --sim --nearest runs/headline_tc/data/transfer_cube --trials 50 --videos 2 --out runs/baselines/transfer_cube_nearest
python evaluate.py --sim --nearest runs/headline_tc/data/transfer_cube --training-seeds --trials 50 --videos 2 --out runs/baselines/transfer_cube_same_scene
python evaluate.py --sim --nearest runs/headline_od/data/open_drawer --trials 50 --videos 2 --out runs/baselines/open_drawer_nearest
python evaluate.py --sim --nearest runs/headline_od/data/open_drawer --training-seeds --trials 50 --videos 2 --out runs/baselines/open_drawer_same_scene
# and the experts' success on the first 50 scene seeds of every task
python sim_env.py expert --trials 50
