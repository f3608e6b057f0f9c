"""The fuzz trials, small: no parser or reader may crash or hang on corrupted input, and the report says so."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import fault_trials

ROOT = Path(__file__).resolve().parents[1]


def test_fuzzing_finds_no_crash_and_no_hang(tmp_path):
    # in a fresh process, as a user runs it: forking one case at a time from the suite's process, grown by the
    # trainings before it, took ten times as long
    out = tmp_path / "fuzz.json"
    command = ["fault_trials.py", "fuzz", "--cases", "200", "--seed", "1", "--out", str(out)]
    res = subprocess.run([sys.executable, *command], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    results = json.loads(out.read_text())
    assert "episode reader: 200 cases" in res.stdout
    assert [r["target"].split(" ")[0] for r in results] == ["status", "Tracer", "episode"]
    for r in results:
        assert r["cases"] == 200 and r["crash"] == 0 and r["hang"] == 0, r["examples"]
        assert r["ok"] > 0 and r["refused"] > 0  # both valid and corrupted input were tried


def test_a_crash_is_counted_and_shown():
    def crashes():
        raise IndexError("out of range")

    r = fault_trials.run_cases("x", iter([lambda: "ok", crashes]), timeout=1.0)
    assert (r["ok"], r["crash"]) == (1, 1) and "IndexError" in r["examples"][0]


def test_a_hang_is_cut_short_and_counted():
    import time

    r = fault_trials.run_cases("x", iter([lambda: time.sleep(10) or "ok"]), timeout=0.2)
    assert r["hang"] == 1 and r["seconds"] < 5


def test_unplug_trials_name_the_device_keep_the_episode_and_stop_the_base():
    r = fault_trials.unplug_trials(trials=4, seed=2, steps=150)
    assert [t["kind"] for t in r["trials"]] == list(fault_trials.UNPLUGS)
    for t in r["trials"]:
        assert t["exit_status"] == 1 and t["named"] and t["partial_episode_saved"], t
        if t["kind"] == "CAN adapter":
            assert t["steps_to_zero"] is None and not t["reached_base"]
        else:  # a zero command after the unplug; how soon is the machine's speed, which the trial itself reports
            assert t["onset_known"] and t["steps_to_zero"] is not None and t["steps_to_zero"] >= 0, t


def test_kill_trials_on_the_emulated_robot_leave_only_whole_episodes():
    r = fault_trials.kill_trials(trials=2, seed=3, on_robot=True)
    assert r["target"] == "kill -9 of teleop.py on the emulated robot" and r["trials"] == 2
    assert r["corrupt"] == 0, r["examples"]


def test_a_failed_unkilled_recording_is_an_error_that_shows_why(monkeypatch):
    """The kills are drawn over an unkilled recording's duration: one that fails has none to give, and the
    error shows the end of what it printed (it showed only an exit status, and so hid why it failed)."""
    failing = "import sys; print('fault: follower_left arm: servo 4: no answer', file=sys.stderr); sys.exit(1)"
    monkeypatch.setattr(fault_trials, "_ROBOT_RECORDING", failing)
    with pytest.raises(RuntimeError, match=r"(?s)unkilled recording failed \(exit status 1\).*servo 4: no answer"):
        fault_trials.kill_trials(trials=1, seed=0, on_robot=True)


def test_the_kill_report_counts_in_words_and_out_writes_the_results(monkeypatch, tmp_path, capsys):
    one = {"target": "kill -9 of teleop.py --sim", "run_seconds": 3.0, "trials": 1, "episodes_left": 1,
           "corrupt": 0, "temporary_files_left": 1, "examples": []}
    monkeypatch.setattr(fault_trials, "kill_trials", lambda trials, seed, on_robot: one)
    assert fault_trials.main(["kill", "--trials", "1", "--out", str(tmp_path / "kill.json")]) == 0
    out = capsys.readouterr().out
    assert "1 kill over a 3.0 s recording; 1 episode file left, 0 corrupt; 1 hidden temporary file left" in out
    assert json.loads((tmp_path / "kill.json").read_text()) == one
    with pytest.raises(SystemExit):  # --json FILE is --out FILE now: --json is a switch in sim_env.py and bench.py
        fault_trials.main(["kill", "--json", str(tmp_path / "kill.json")])
