"""Second looks at the evaluations kept in results/: the comparisons and diagnoses their notes cite.

evaluate.py writes one results.json per evaluation, a record per trial: its scene seed, the stage it reached
and where the base stopped. A success table answers how often a policy succeeds; the notes in results/ also
ask questions that need the trials themselves, and this file answers them, so that every number they cite
can be made again from the committed files (and is tested) instead of by scripts left beside the runs:

    paired         Do two policies succeed in the same scenes? Seed-by-seed counts of two evaluations on the
                   same scene seeds, an exact sign test on the seeds where they disagree, and the count of
                   seeds both succeed in that two independent coins of their rates would give.
    park-vs-scene  Does a policy steer by what it sees? The stop's error across the cabinet, fitted to each
                   scene's layout (rebuilt from its seed, nothing rendered).
    grasp-misses   Where were the hands when the grasp failed? Reruns a checkpoint's trials and records each
                   hand's closest approach to its handle, or summarizes such a record.

From the repository root:

    python analysis.py paired results/table1/open_drawer_cotrain_width32_dec1_qpos_noise_20k_fp32_s0 \
        results/table1/open_drawer_mobile_only_width32_dec1_qpos_noise_20k_fp32_s0
    d=results/open_drawer_recipe/open_drawer_cotrain_16k_s0
    python analysis.py park-vs-scene $d/results.json $d/more_seeds/results.json
    python analysis.py grasp-misses --ckpt runs/od_long_s0/act/policy_last.ckpt --out misses_16000_steps.json
    python analysis.py grasp-misses --misses $d/misses_16000_steps.json --results $d
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from math import comb
from pathlib import Path

import numpy as np

from evaluate import SIM_BASE_DELAY, ChunkExecutor, Timing, policy_trial
from sim_env import SimEnv

GRASP = 1  # open_drawer's stages: a trial at stage 1 or beyond arrived at the cabinet, beyond 1 it grasped

# -----------------------------------------------------------------------------
# paired: two policies, scene by scene


def load_trials(folder: str | os.PathLike) -> dict[int, dict]:
    """A run's trials by scene seed, from its results.json and its more_seeds/results.json if there: the
    notes evaluate a policy on seeds 100000-100049 first and on 100050-100099 in more_seeds/."""
    folder = Path(folder)
    found = [f for f in (folder / "results.json", folder / "more_seeds" / "results.json") if f.exists()]
    if not found:
        raise ValueError(f"{folder}: no results.json")
    return {t["seed"]: t for f in found for t in json.loads(f.read_text())["trials"]}


def sign_test(a: int, b: int) -> float:
    """Two-sided exact p of a split of a + b discordant seeds at least as uneven as a against b, were either
    policy equally likely to be the one that succeeds. Seeds where both succeed or both fail say nothing of
    which policy is better, so they are left out."""
    n, k = a + b, min(a, b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2**n)


def format_p(p: float) -> str:
    """Two decimals, and one significant digit below 0.01, where two decimals would read 0.00."""
    return f"{p:.2f}" if p >= 0.01 else f"{p:.1g}"


def pair_counts(a: dict[int, dict], b: dict[int, dict], ok: Callable[[dict], bool],
                among: Callable[[dict], bool] = lambda t: True) -> dict:
    """Seed-by-seed counts of `ok` over the seeds both runs hold where `among` holds for both trials.
    `independent` is how many seeds both would succeed in, were the two runs independent coins of their own
    rates on these seeds: near it, no scene is reliably easy or hard for both."""
    seeds = [s for s in a if s in b and among(a[s]) and among(b[s])]
    both = sum(ok(a[s]) and ok(b[s]) for s in seeds)
    only_a = sum(ok(a[s]) and not ok(b[s]) for s in seeds)
    only_b = sum(ok(b[s]) and not ok(a[s]) for s in seeds)
    n = len(seeds)
    return {"seeds": n, "both": both, "neither": n - both - only_a - only_b, "only_a": only_a, "only_b": only_b,
            "independent": (both + only_a) * (both + only_b) / n if n else 0.0,
            "p": sign_test(only_a, only_b)}


def paired_table(runs: dict[str, dict[int, dict]]) -> str:
    """Markdown: for every pair of runs, the whole task over all common seeds and the grasp over the seeds
    where both arrived (a grasp can only fail once the base got there)."""
    measures = [("whole task", lambda t: t["success"], lambda t: True),
                ("grasp, both arrived", lambda t: t["stage"] > GRASP, lambda t: t["stage"] >= GRASP)]
    lines = ["| A | B | measure | seeds | both succeed | both fail | only A | only B | both, if independent | "
             "sign test p |", "|---|---|---|---|---|---|---|---|---|---|"]
    for (name_a, a), (name_b, b) in itertools.combinations(runs.items(), 2):
        for measure, ok, among in measures:
            c = pair_counts(a, b, ok, among)
            lines.append(f"| {name_a} | {name_b} | {measure} | {c['seeds']} | {c['both']} | {c['neither']} | "
                         f"{c['only_a']} | {c['only_b']} | {c['independent']:.1f} | {format_p(c['p'])} |")
    return "\n".join(lines)


# -----------------------------------------------------------------------------
# park-vs-scene: does the stop follow the scene?


def scene_layout(env: SimEnv, seed: int) -> tuple[float, float, float]:
    """What the camera shows of a scene at the start: the cabinet's sideways offset (m) and yaw (rad, 0 when
    it faces the robot's start) and the base's starting yaw (rad). Rebuilt from the seed, as the trial was."""
    env.reset(seed)
    T = env.task.T_cab
    cab_yaw = math.remainder(math.atan2(T[1, 0], T[0, 0]) - math.pi, 2 * math.pi)
    return float(T[1, 3]), cab_yaw, float(env.task.base_start[2])


def layout_fit(env: SimEnv, trials: Iterable[dict]) -> tuple[int, np.ndarray, float]:
    """Least squares of each arrived trial's stop error across the cabinet on its scene's layout: the number
    of stops, the coefficients (per m of cabinet offset, per rad of cabinet yaw, per rad of start yaw, a
    constant) and R^2. An expert's parking error is a random draw per scene, unrelated to the layout; a
    policy that drives the same path whatever it sees stops off by minus the cabinet's offset (a coefficient
    near -1, R^2 near 1)."""
    X, y = [], []
    for t in trials:
        park = t.get("park")
        if not (park and park.get("navigated")):
            continue
        X.append([*scene_layout(env, t["seed"]), 1.0])
        y.append(park["across_m"])
    X, y = np.array(X), np.array(y)
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    r2 = 1.0 - ((y - X @ coef) ** 2).sum() / ((y - y.mean()) ** 2).sum()
    return len(y), coef, float(r2)


def park_vs_scene_table(paths: Sequence[str]) -> str:
    """Markdown: one row per results.json, as the notes' parking tables quote it."""
    env = SimEnv("open_drawer", cameras=())
    lines = ["| results | stops | across per m of cabinet y | per rad of cabinet yaw | per rad of start yaw | R^2 |",
             "|---|---|---|---|---|---|"]
    try:
        for path in paths:
            n, c, r2 = layout_fit(env, json.loads(Path(path).read_text())["trials"])
            lines.append(f"| {path} | {n} | {c[0]:.2f} | {c[1]:.2f} | {c[2]:.2f} | {r2:.2f} |")
    finally:
        env.close()
    return "\n".join(lines)


# -----------------------------------------------------------------------------
# grasp-misses: where the hands were when the grasp failed

SIDES = ("left", "right")
NEAR, FAR = 0.015, 0.04  # m: a miss by up to NEAR is a near miss; beyond FAR the hand reached somewhere else


def hand_kind(closest_m: Sequence[float], touched: bool) -> str:
    """A hand's outcome while the grasp was due: it touched its handle, or missed it near (up to 1.5 cm),
    by 1.5 to 4 cm, or by more (reached somewhere else)."""
    d = float(np.linalg.norm(closest_m))
    return "touched" if touched else "near" if d <= NEAR else "missed" if d <= FAR else "elsewhere"


def miss_trial(env: SimEnv, policy, executor: ChunkExecutor, seed: int, episode_len: int) -> dict:
    """One trial, as evaluate.py runs it, recording each hand's closest approach to its handle's grip point
    in the cabinet's frame (x out of the drawer front toward the robot, y along it, z up) from the stop
    until the grasp: that says whether a failed grasp misjudged the handles' place or closed badly on them."""
    task = env.task
    best: dict[str, np.ndarray | None] = {s: None for s in SIDES}
    touched = {s: False for s in SIDES}
    stage = 0
    for obs in policy_trial(env, policy, executor, seed, episode_len, Timing(), None):
        stage = int(obs["stage"])
        if stage != GRASP:
            continue
        R = task.T_cab[:3, :3]
        for s in SIDES:
            off = R.T @ (env.tcp_pose(s)[:3, 3] - task.handle(env, s))
            if best[s] is None or np.linalg.norm(off) < np.linalg.norm(best[s]):
                best[s] = off
            touched[s] |= bool(task._holding(env, s))
    hands = {s: None if best[s] is None else {"closest_m": np.round(best[s], 4).tolist(),
                                              "kind": hand_kind(best[s], touched[s])} for s in SIDES}
    return {"seed": seed, "stage": stage, "hands": hands}


def record_misses(ckpt: str, seeds: range, episode_len: int | None = None) -> list[dict]:
    """A checkpoint's trials on `seeds` with the default chunk execution, in one process (the outcomes of
    evaluate.py's, which runs each seed's trial the same way in any worker)."""
    import torch  # only a rerun needs the policy: the other analyses read files alone

    from cotrain import load_policy

    torch.set_num_threads(1)
    policy = load_policy(ckpt)
    env = SimEnv("open_drawer", image_size=tuple(policy.image_size), cameras=tuple(policy.camera_names),
                 lazy_images=True)
    executor = ChunkExecutor(policy.chunk_size, None, False, SIM_BASE_DELAY)
    try:
        return [miss_trial(env, policy, executor, s, episode_len or env.episode_len) for s in seeds]
    finally:
        env.close()


MISS_ROWS = [  # a failed grasp's two hands (their kinds, sorted), as the notes' table names them
    ("one hand touched its handle, the other reached somewhere else (more than 4 cm off)", ("elsewhere", "touched")),
    ("both hands touched their handles, but never both at once", ("touched", "touched")),
    ("one touched, the other missed by 1.5 to 4 cm", ("missed", "touched")),
    ("one touched, the other missed by under 1.5 cm", ("near", "touched")),
]


def miss_summary(records: Sequence[dict], trials: dict[int, dict] | None = None) -> dict:
    """Counts of the failed grasps by where the two hands got, and per kind of hand the median closest
    approach (cm). With the evaluation's trials (load_trials), also how many of the hands that reached
    somewhere else did so from a stop inside the range of the demonstrations' stops."""
    failed = [r for r in records if r["stage"] == GRASP]
    pairs = collections.Counter(tuple(sorted(h["kind"] for h in r["hands"].values())) for r in failed)
    rows = {label: pairs[kinds] for label, kinds in MISS_ROWS}
    rows["neither touched"] = sum(n for kinds, n in pairs.items() if "touched" not in kinds)
    hands = [(r, h) for r in failed for h in r["hands"].values()]
    medians = {}
    for kind in ("near", "missed", "elsewhere"):
        offs = np.array([h["closest_m"] for _, h in hands if h["kind"] == kind])
        if len(offs):
            medians[kind] = {"hands": len(offs), "median_cm": np.round(np.median(offs, 0) * 100, 1).tolist()}
    out = {"trials": len(records), "never_arrived": sum(r["stage"] < GRASP for r in records),
           "grasped": sum(r["stage"] > GRASP for r in records), "failed": len(failed), "rows": rows,
           "medians": medians}
    if trials is not None:
        far = [r["seed"] for r, h in hands if h["kind"] == "elsewhere"]
        missing = sorted(set(far) - set(trials))
        if missing:
            raise ValueError(f"the evaluation holds no trial of seeds {missing}: another evaluation's record?")
        out["elsewhere_from_inside"] = sum(bool(trials[s]["park"].get("inside_demonstrated")) for s in far)
    return out


def format_misses(s: dict) -> str:
    """The summary as the notes' table, one column."""
    lines = [f"{s['trials']} trials: {s['never_arrived']} never reached the cabinet, {s['grasped']} grasped, "
             f"{s['failed']} failed the grasp (of {s['trials'] - s['never_arrived']} that arrived)", "",
             "| failed grasps, by where the two hands got | trials |", "|---|---|"]
    lines += [f"| {label} | {n} |" for label, n in s["rows"].items()]
    if "elsewhere_from_inside" in s:
        far = s["medians"].get("elsewhere", {}).get("hands", 0)
        lines.append(f"| hands more than 4 cm off: from stops inside the demonstrations' range | "
                     f"{s['elsewhere_from_inside']} of {far} |")
    for kind, m in s["medians"].items():
        xyz = ", ".join(f"{v:.1f}" for v in m["median_cm"])
        lines.append(f"| hands {kind}: their closest approach, median (x, y, z) | ({xyz}) cm, "
                     f"{m['hands']} hand{'s' * (m['hands'] != 1)} |")
    return "\n".join(lines)


# -----------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    pp = sub.add_parser("paired", help="seed-by-seed comparison of runs evaluated on the same scene seeds")
    pp.add_argument("folders", nargs="+", help="run folders (results.json, and more_seeds/ if there)")
    ps = sub.add_parser("park-vs-scene", help="fit the stops across the cabinet to each scene's layout")
    ps.add_argument("results", nargs="+", help="results.json files of open_drawer evaluations")
    pg = sub.add_parser("grasp-misses", help="where the hands were when the grasp failed")
    source = pg.add_mutually_exclusive_group(required=True)
    source.add_argument("--ckpt", help="rerun this checkpoint's trials (writes --out)")
    source.add_argument("--misses", help="summarize a record written before by --ckpt ... --out")
    pg.add_argument("--out", type=Path, help="with --ckpt: where the trials' records go (JSON)")
    pg.add_argument("--seeds", type=int, nargs=2, default=(100000, 100100), metavar=("FIRST", "END"),
                    help="with --ckpt: scene seeds FIRST..END-1 (default: the notes' 100 unseen seeds)")
    pg.add_argument("--episode-len", type=int, help="with --ckpt: a trial's steps (default: the task's episode)")
    pg.add_argument("--results", help="the evaluation's run folder, for where each trial's base stopped")
    args = p.parse_args(argv)
    try:
        if args.command == "paired":
            if len(args.folders) < 2:
                raise ValueError("paired needs two run folders or more")
            print(paired_table({Path(f).name: load_trials(f) for f in args.folders}))
        elif args.command == "park-vs-scene":
            print(park_vs_scene_table(args.results))
        else:
            if args.ckpt:
                if args.out is None:
                    raise ValueError("grasp-misses --ckpt needs --out")
                records = record_misses(args.ckpt, range(*args.seeds), args.episode_len)
                tmp = args.out.with_name(f".{args.out.name}.tmp")
                tmp.write_text(json.dumps(records, indent=1))
                os.replace(tmp, args.out)
            else:
                records = json.loads(Path(args.misses).read_text())
            print(format_misses(miss_summary(records, load_trials(args.results) if args.results else None)))
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
