# the command that made these results, from the repository root: the README's first command with one decoder
# layer instead of the cpu preset's four, on a 2-core CPU without native bf16 (so --precision auto trains in fp32):
TRAIN_ARGS=--dec-layers\ 1 PYTHON=.venv/bin/python bash sim_pipeline.sh
# (run with OUT=runs/main_d1 in a working tree whose .venv was installed already: add about a minute for
#  python3 -m venv .venv && .venv/bin/pip install -r requirements.txt)
