import json
import os
import re
import subprocess
from pathlib import Path

import pytest

import tables
from evaluate import success_table


def write_run(folder, kind, static_prob, seed, stages_reached, names=("navigate", "grasp"), train_s=600):
    """A results.json as evaluate.py writes one (the keys tables.py reads), and sim_pipeline.sh's times.json."""
    records = [{"stage": s, "success": s == len(names)} for s in stages_reached]
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({
        "mode": "policy", "task": "open_drawer", "latency": {"mean_ms": 31.7},
        "policy": {"kind": kind, "step": 100, "training": {"static_prob": static_prob, "seed": seed}},
        **success_table(records, names)}))
    (folder / "times.json").write_text(json.dumps({"collect_s": 60, "train_s": train_s, "evaluate_s": 30}))


def test_one_row_per_run_in_the_papers_order_with_its_cells_and_costs(tmp_path):
    write_run(tmp_path / "od_vinn_mobile_only_s0", "vinn", 0.0, 0, [0, 1, 2])
    write_run(tmp_path / "od_act_mobile_only_s0", "act", 0.0, 0, [2, 2, 1, 0])
    write_run(tmp_path / "od_act_cotrained_s0", "act", 0.5, 0, [2, 2, 2, 1], train_s=4800)
    out = tmp_path / "README.md"
    assert tables.main([str(tmp_path), "--out", str(out)]) == 0
    rows = [line for line in out.read_text().splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [r.split(" | ")[:2] for r in rows] == [["| ACT", "yes (0.5)"], ["| ACT", "no"],
                                                   ["| VINN + chunking", "no"]]
    assert "| 75 (3/4) [30-95] |" in rows[0] and "| 80 | 32 |" in rows[0]  # grasp, then minutes and ms
    assert "[od_act_cotrained_s0](od_act_cotrained_s0/results.md)" in rows[0]
    assert "**33 (1/3) [6-79]**" in rows[2]
    saved = json.loads(out.with_suffix(".json").read_text())
    assert len(saved) == 3 and {r["kind"] for r in saved} == {"act", "vinn"}


def test_runs_whose_sub_tasks_differ_are_not_put_in_one_table(tmp_path):
    write_run(tmp_path / "a", "act", 0.5, 0, [1])
    write_run(tmp_path / "b", "act", 0.0, 0, [1], names=("navigate", "open"))
    with pytest.raises(ValueError, match="sub-tasks differ"):
        tables.comparison_table(tables.find_runs([tmp_path]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no results.json under .*empty"):
        tables.find_runs([tmp_path / "empty"])
    with pytest.raises(ValueError, match="not found: .*gone.json"):  # a run named but missing is not dropped
        tables.find_runs([tmp_path / "a", tmp_path / "gone.json"])


def test_a_results_file_named_adds_that_run_alone_beside_the_folders(tmp_path):
    """A run kept outside the table's folder joins it by its results.json, without the other evaluations
    (more seeds, training scenes) that its folder holds."""
    write_run(tmp_path / "table" / "od_act_cotrained_s0", "act", 0.5, 0, [2, 1])
    elsewhere = tmp_path / "od_act_20k"
    write_run(elsewhere, "act", 0.5, 0, [2, 2, 2])
    write_run(elsewhere / "more_seeds", "act", 0.5, 0, [0])
    runs = tables.find_runs([tmp_path / "table", elsewhere / "results.json"])
    assert sorted(r["path"] for r in runs) == [str(elsewhere), str(tmp_path / "table" / "od_act_cotrained_s0")]
    assert len(tables.find_runs([tmp_path / "table", elsewhere])) == 3  # a folder brings all it holds
    for r in runs:  # rows told apart by steps alone come in order of steps, not of their paths
        r["steps"] = 12000 if r["path"] == str(elsewhere) else 8000
    rows = [line for line in tables.comparison_table(runs).splitlines() if line.startswith("| ACT")]
    assert [r.split(" | ")[3] for r in rows] == ["8000", "12000"]


def test_the_committed_table2_readme_is_what_table2_sh_rebuilds(monkeypatch):
    """results/table2/README.md is tables.py's table of results/table2 and the runs table2.sh's ALSO_RESULTS
    names by default: moving a run without rebuilding the table, or the script's paths not following a move,
    fails here."""
    root = Path(__file__).resolve().parents[1]
    script = (root / "table2.sh").read_text()
    default = re.search(r"ALSO_RESULTS=\$\{ALSO_RESULTS-\$\((.*?)\)\}\n", script, re.S).group(1)
    env = {k: v for k, v in os.environ.items() if k != "ALSO_RESULTS"}
    also = subprocess.run(["bash", "-c", default], capture_output=True, text=True, check=True, env=env).stdout.split()
    assert len(also) == 4 and all((root / p).is_file() for p in also), also
    monkeypatch.chdir(root)  # the table links its runs relative to the README, as table2.sh runs it
    table = tables.comparison_table(tables.find_runs(["results/table2", *also]), Path("results/table2"))
    assert (root / "results" / "table2" / "README.md").read_text() == table + "\n"


def test_table2_sh_defaults_are_the_settings_of_the_measured_cells():
    """Run as it stands, table2.sh trains each cell as the committed cell was trained (its command.sh): the
    steps and training flags of each policy. The script's defaults drifting from the table fails here."""
    import shlex

    root = Path(__file__).resolve().parents[1]
    script = (root / "table2.sh").read_text()

    def default(name: str) -> str:
        return re.search(rf'^{name}=\$\{{{name}:?-"?(.*?)"?\}}', script, re.M).group(1)

    cells = sorted((root / "results" / "table2").glob("*/command.sh"))
    assert len(cells) == 10
    for command in cells:
        line = next(x for x in command.read_text().splitlines() if x.endswith("bash sim_pipeline.sh"))
        settings = dict(word.split("=", 1) for word in shlex.split(line) if "=" in word)
        policy = settings["POLICY"].upper()
        assert settings["STEPS"] == default(f"STEPS_{policy}"), command
        assert settings["TRAIN_ARGS"] == default(f"ARGS_{policy}"), command
