"""Tests for bench.py's own plumbing (not its timings, which depend on the machine): the measurements it is
asked for are the ones it makes."""

import json

import pytest

import bench
from episodes import CAMERA_NAMES


def test_bench_variants_parse_into_config_fields_and_reject_malformed_ones():
    assert bench.parse_variant("dec_layers=1, shared_backbone=True,backbone_norm=group_norm,lr=3e-4") == {
        "dec_layers": 1, "shared_backbone": True, "backbone_norm": "group_norm", "lr": 3e-4}
    assert bench.parse_variant("") == {}  # the preset itself
    for bad in ("dec_layers", "dec_layers=", "=1", "dec_layers=1,,lr"):
        with pytest.raises(ValueError, match="--variants: expected FIELD=VALUE"):
            bench.parse_variant(bad)


def test_bench_measures_each_variant_in_its_own_process(capsys):
    """The variant must reach the child process's model: one decoder layer more is one layer's parameters more."""
    bench.main(["--only", "train", "--presets", "tiny", "--image-size", "24", "32", "--steps", "1",
                "--variants", "dec_layers=1", "dec_layers=2", "--json"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [r["variant"] for r in rows] == ["dec_layers=1", "dec_layers=2"]
    assert rows[1]["params_m"] > rows[0]["params_m"]
    with pytest.raises(ValueError, match="--variants"):  # before any measurement runs
        bench.main(["--only", "train", "--presets", "tiny", "--variants", "dec_layers"])


def test_bench_times_a_vinn_query_against_an_index_of_the_size_asked(capsys):
    """A VINN query is its encoders plus the search of the whole index, so the index must be built, at the size
    --index-size names, in the child process that measures it."""
    bench.main(["--only", "infer", "--policy", "vinn", "--presets", "tiny", "--reps", "1", "--index-size", "50",
                "--precision", "fp32", "--json"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [(r["policy"], r["image_size"], r["index_size"]) for r in rows] == [
        ("vinn", [120, 160], 50), ("vinn", [480, 640], 50)]
    assert all(r["ms_per_query"] > 0 and r["k"] == 10 for r in rows)


def test_bench_times_the_sim_step_of_each_task_asked_at_the_size_asked(capsys):
    """Each task's step is timed in its own child process, from that task's expert, with every camera."""
    bench.main(["--only", "sim", "--tasks", "transfer_cube", "open_drawer", "--image-size", "24", "32",
                "--sim-steps", "3", "--json"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [(r["task"], r["image_size"], r["steps"]) for r in rows] == [
        ("transfer_cube", [24, 32], 3), ("open_drawer", [24, 32], 3)]
    assert all(list(r["render_ms"]) == list(CAMERA_NAMES) for r in rows)
    assert all(r["step_ms"] > 0 and r["physics_ms"] > 0 for r in rows)
