# the command that made these results, from the repository root: the README's first command, on a fresh
# clone (sim_pipeline.sh's defaults):
python3 -m venv .venv && .venv/bin/pip install -r requirements.txt && PYTHON=.venv/bin/python bash sim_pipeline.sh
