"""The main job end to end, tiny: collect episodes in sim, co-train ACT on them, evaluate it in sim."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{args[0]} failed:\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"
    return res


def test_collect_cotrain_evaluate(tmp_path):
    mobile, static, runs = tmp_path / "mobile", tmp_path / "static", tmp_path / "run"
    run("teleop.py", "--sim", "--task", "open_drawer", "--episodes", "3", "--out", str(mobile),
        "--image-size", "24", "32")
    run("teleop.py", "--sim", "--task", "transfer_cube", "--episodes", "1", "--out", str(static),
        "--image-size", "24", "32")
    run("episodes.py", "check", str(mobile), str(static))
    run("cotrain.py", "--mobile", str(mobile), "--static", str(static), "--preset", "tiny", "--steps", "20",
        "--val-every", "10", "--val-batches", "1", "--workers", "0", "--out", str(runs))
    assert (runs / "policy_best.ckpt").exists() and (runs / "policy_last.ckpt").exists()
    out = run("evaluate.py", "--ckpt", str(runs / "policy_best.ckpt"), "--sim", "--task", "open_drawer",
              "--trials", "2", "--max-steps", "60", "--videos", "1", "--temporal-ensemble", "--base-delay", "3")
    results = json.loads((runs / "eval_open_drawer" / "results.json").read_text())
    assert len(results["trials"]) == 2
    assert [s["name"] for s in results["stages"]] == ["navigate", "grasp", "open", "release"]
    train_seeds = {0, 1, 2, 3, 4, 5, 6, 7}
    assert not {t["seed"] for t in results["trials"]} & train_seeds
    assert "navigate" in out.stdout
