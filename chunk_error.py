"""Offline chunk error: how far a trained policy's action chunks are from the demonstrated ones, on the
validation episodes it was trained beside.

A rollout's success (evaluate.py) is what counts, but one number mixes how well the policy fits its
demonstrations with how its errors compound in closed loop. The training losses cannot compare fits either:
ACT's is an L1 in mean/std units plus a KL term, Diffusion's a noise or clean-chunk MSE at random noise levels,
VINN's a BYOL loss. This queries the policy as evaluate.py does (LoadedPolicy.act, raw frames and qpos in, a
chunk in real units out) at every --every-th step of each validation episode, and reports the mean absolute
error between its chunk and the next actions of the demonstration, per action dimension, in real units
(radians, gripper units, m/s and rad/s). Each query weighs the same; near an episode's end the chunk is
compared over the actions the demonstration has left.

    python chunk_error.py runs/NAME/policy_last.ckpt [more.ckpt ...]
    python chunk_error.py runs/NAME/policy_last.ckpt --start 0 --stop 150 --out results/NAME/chunk_error.json

The validation episodes are the checkpoint's own: its training --mobile folders, split with its --train-ratio
and --seed (cotrain.split_episodes), unless --data names the folders (the same recording, moved).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import cli
from cotrain import CheckpointError, EpisodeSet, LoadedPolicy, load_policy, split_episodes
from episodes import ACTION_NAMES, EpisodeError

GROUPS = {"arms": slice(0, 14), "left arm": slice(0, 6), "right arm": slice(7, 13),
          "grippers": [6, 13], "base": slice(14, 16)}  # "arms": the 14 joint and gripper targets


@dataclass
class Config:
    ckpts: list[str]                      # checkpoints (cotrain.py's policy_best.ckpt or policy_last.ckpt)
    data: list[str] | None = None         # the mobile episode folders; unset: each checkpoint's training --mobile
    every: int = 25                       # a query every this many steps of each validation episode
    start: int = 0                        # first step queried in each episode
    stop: int | None = None               # query only steps below this one (the reach and grasp: 0 150); unset: all
    out: str | None = None                # write the errors as JSON to this file


def chunk_errors(policy: LoadedPolicy, data: EpisodeSet, episodes: Sequence[int], every: int = 25,
                 start: int = 0, stop: int | None = None) -> dict:
    """Mean absolute error per action dimension of the policy's chunks against the demonstrated actions."""
    if every < 1:
        raise ValueError(f"--every must be at least 1, got {every}")
    errors = []
    for i in episodes:
        last = int(data.lengths[i]) - 1 if stop is None else min(stop, int(data.lengths[i]) - 1)
        for t in range(start, last, every):
            chunk = policy.act(dict(zip(data.cameras, data.images(i, t), strict=True)), data.qpos[i][t])
            demo = data.action[i][t:t + policy.chunk_size]
            errors.append(np.abs(chunk[:len(demo)] - demo).mean(0))
    if not errors:
        window = f"from step {start}" + (f" below {stop}" if stop is not None else " before their last")
        raise ValueError(f"no step to query: episodes {list(episodes)} have none {window}")
    per_dim = np.mean(np.asarray(errors, np.float64), 0)
    return {"queries": len(errors), "per_dim": dict(zip(ACTION_NAMES, per_dim.round(6).tolist(), strict=True)),
            **{name: round(float(per_dim[s].mean()), 6) for name, s in GROUPS.items()}}


def validation_episodes(policy: LoadedPolicy, dirs: list[str] | None = None) -> tuple[EpisodeSet, np.ndarray]:
    """The episodes the checkpoint was trained beside, and which of them it held out for validation."""
    train = policy.train_config
    dirs = dirs or train.get("mobile")
    if not dirs:
        raise CheckpointError(f"{policy.path}: records no training --mobile folders; pass --data")
    missing = [d for d in dirs if not Path(d).exists()]
    if missing:
        raise EpisodeError(f"{policy.path}: trained on {', '.join(missing)}, which is not there (moved?); "
                           "pass --data with the folders it is in now")
    data = EpisodeSet(dirs, policy.camera_names, int(train.get("base_smoothing", 1)))
    seeds = {int(s) for s in data.seeds if s is not None}
    if policy.data_seeds and seeds != policy.data_seeds:
        raise EpisodeError(f"{', '.join(dirs)}: its episodes' scene seeds are not the {len(policy.data_seeds)} "
                           f"that {policy.path} was trained on ({len(seeds & policy.data_seeds)} in common); "
                           f"pass --data with the recording it trained on")
    _, val = split_episodes(len(data), float(train.get("train_ratio", 0.9)), int(train.get("seed", 0)))
    if not len(val):
        raise CheckpointError(f"{policy.path}: trained with --train-ratio {train.get('train_ratio')}, so no "
                              "episode was held out to measure on")
    return data, val


def shown(path: str | os.PathLike) -> str:
    """A path as a results file should name it: relative to the working folder when inside it, so that no
    machine's folders are written into results."""
    here, full = Path.cwd().resolve(), Path(path).resolve()
    return str(full.relative_to(here)) if full.is_relative_to(here) else str(path)


def markdown(rows: Sequence[dict]) -> str:
    head = "| checkpoint | step | queries | " + " | ".join(GROUPS) + " |"
    lines = [head, "|---" * (len(GROUPS) + 3) + "|"]
    for r in rows:
        lines.append(f"| {r['ckpt']} | {r['step']} | {r['queries']} | "
                     + " | ".join(f"{r[name]:.4f}" for name in GROUPS) + " |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("ckpts", nargs="+", metavar="CKPT", help=cli.field_help(Config)["ckpts"])
    for name in ("data", "every", "start", "stop", "out"):
        cli.add_field(p, Config, name)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    cfg = Config(**vars(build_parser().parse_args(argv)))
    rows = []
    try:
        for path in cfg.ckpts:
            policy = load_policy(path)
            data, val = validation_episodes(policy, cfg.data)
            errors = chunk_errors(policy, data, val, cfg.every, cfg.start, cfg.stop)
            rows.append({"ckpt": shown(path), "kind": policy.kind, "step": policy.step,
                         "episodes": [shown(data.paths[i]) for i in val], **errors})
    except (ValueError, OSError) as e:  # CheckpointError and EpisodeError are ValueErrors
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"mean absolute error of the chunks, real units; a query every {cfg.every} steps from step {cfg.start}"
          + (f" below {cfg.stop}" if cfg.stop is not None else ""))
    print(markdown(rows))
    if cfg.out:
        out = Path(cfg.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(json.dumps({"every": cfg.every, "start": cfg.start, "stop": cfg.stop, "runs": rows},
                                  indent=1) + "\n")
        os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
