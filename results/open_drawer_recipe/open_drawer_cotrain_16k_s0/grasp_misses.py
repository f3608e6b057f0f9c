"""Where each hand was when an open_drawer policy missed the grasp: the diagnosis behind this folder's notes.

Reruns a checkpoint's trials (the same outcomes as evaluate.py: one process, the default chunk execution)
and records, for each hand, its closest approach to its handle's grip point in the cabinet's frame (x out of
the drawer front toward the robot, y along the front, z up) and whether it ever touched the handle.
From the repository root:

    python results/open_drawer_cotrain_16k_s0/grasp_misses.py runs/od_long_s0/act/policy_last.ckpt \
        --seeds 100000 100100 --out misses.json
"""

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from cotrain import load_policy  # noqa: E402
from evaluate import SIM_BASE_DELAY, ChunkExecutor, Timing, policy_trial  # noqa: E402
from sim_env import SimEnv  # noqa: E402

SIDES = ("left", "right")
NEAR, FAR = 0.015, 0.04   # m: a miss by up to NEAR is a near miss, beyond FAR the hand reached somewhere else


def trial(env: SimEnv, policy, executor: ChunkExecutor, seed: int) -> dict:
    task = env.task
    best = {s: None for s in SIDES}
    touched = {s: False for s in SIDES}
    stage = 0
    for obs in policy_trial(env, policy, executor, seed, env.episode_len, Timing(), None):
        stage = int(obs["stage"])
        if stage != 1:   # from the stop to the grasp
            continue
        R = task.T_cab[:3, :3]
        for s in SIDES:
            off = R.T @ (env.tcp_pose(s)[:3, 3] - task.handle(env, s))
            if best[s] is None or np.linalg.norm(off) < np.linalg.norm(best[s]):
                best[s] = off
            touched[s] |= bool(task._holding(env, s))
    hands = {}
    for s in SIDES:
        if best[s] is None:
            hands[s] = None
            continue
        d = float(np.linalg.norm(best[s]))
        kind = "touched" if touched[s] else "near" if d <= NEAR else "missed" if d <= FAR else "elsewhere"
        hands[s] = {"closest_m": np.round(best[s], 4).tolist(), "kind": kind}
    return {"seed": seed, "stage": stage, "hands": hands}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt")
    ap.add_argument("--seeds", type=int, nargs=2, default=(100000, 100100), help="first, end (exclusive)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.ckpt)
    env = SimEnv("open_drawer", image_size=tuple(policy.image_size), cameras=tuple(policy.camera_names),
                 lazy_images=True)
    executor = ChunkExecutor(policy.chunk_size, None, False, SIM_BASE_DELAY)
    records = [trial(env, policy, executor, seed) for seed in range(*args.seeds)]
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(records, indent=1))
    tmp.rename(args.out)
    failed = [r for r in records if r["stage"] == 1]
    pairs = collections.Counter("+".join(sorted(h["kind"] for h in r["hands"].values())) for r in failed)
    print(f"{len(records)} trials: {sum(r['stage'] == 0 for r in records)} never reached the cabinet, "
          f"{sum(r['stage'] >= 2 for r in records)} grasped, {len(failed)} failed the grasp")
    for pair, n in pairs.most_common():
        print(f"  {n:3d}  {pair}")
    for kind in ("near", "missed", "elsewhere"):
        offs = np.array([h["closest_m"] for r in failed for h in r["hands"].values() if h["kind"] == kind])
        if len(offs):
            median = np.round(np.median(offs, 0) * 100, 1).tolist()
            print(f"  {kind}: {len(offs)} hands, median closest (x, y, z) {median} cm, "
                  f"median |y| {np.median(abs(offs[:, 1])) * 100:.1f} cm")
    env.close()


if __name__ == "__main__":
    main()
