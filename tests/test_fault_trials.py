"""The fuzz trials, small: no parser or reader may crash or hang on corrupted input, and the report says so."""

import json
import subprocess
import sys
from pathlib import Path

import fault_trials

ROOT = Path(__file__).resolve().parents[1]


def test_fuzzing_finds_no_crash_and_no_hang(tmp_path):
    # in a fresh process, as a user runs it: forking one case at a time from the suite's process, grown by the
    # trainings before it, took ten times as long
    out = tmp_path / "fuzz.json"
    command = ["fault_trials.py", "fuzz", "--cases", "200", "--seed", "1", "--json", str(out)]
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
        else:
            assert t["steps_to_zero"] <= fault_trials.KNOWN_AFTER_STEPS[t["kind"]] + 1.5, t


def test_kill_trials_on_the_emulated_robot_leave_only_whole_episodes():
    r = fault_trials.kill_trials(trials=2, seed=3, on_robot=True)
    assert r["target"] == "kill -9 of teleop.py on the emulated robot" and r["trials"] == 2
    assert r["corrupt"] == 0, r["examples"]
