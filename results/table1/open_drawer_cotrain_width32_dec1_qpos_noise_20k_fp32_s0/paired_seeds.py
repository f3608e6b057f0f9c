"""Do two policies fail in the same scenes? The paired comparison behind this folder's notes.

Each argument is a results folder whose results.json (and more_seeds/results.json, if there) hold trials on
the same scene seeds as the others'. For every pair of folders it counts, seed by seed, the whole task and
the grasp (over the seeds where both policies arrived), beside the count of seeds where both succeed that
two independent coins of the same rates would give. From the repository root:

    python results/open_drawer_cotrain_width32_dec1_qpos_noise_20k_fp32_s0/paired_seeds.py \
        results/open_drawer_cotrain_width32_dec1_qpos_noise_fp32_s0 \
        results/open_drawer_cotrain_width32_dec1_qpos_noise_20k_fp32_s0 \
        results/open_drawer_cotrain_16k_s0 results/open_drawer_cotrain_drive_push_s0
"""

import argparse
import itertools
import json
from math import comb
from pathlib import Path

GRASP = 1  # index of the grasp in open_drawer's stages: a trial that reached stage 1 arrived, stage 2 grasped


def trials(folder: Path) -> dict[int, dict]:
    """Trials by scene seed, from the folder's results.json and its more_seeds/ if there."""
    files = [folder / "results.json", folder / "more_seeds" / "results.json"]
    found = [f for f in files if f.exists()]
    if not found:
        raise SystemExit(f"{folder}: no results.json")
    return {t["seed"]: t for f in found for t in json.loads(f.read_text())["trials"]}


def sign_test(a: int, b: int) -> float:
    """Two-sided exact p of a split of a + b discordant seeds at least as uneven as a to b."""
    n, k = a + b, min(a, b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2 ** n)


def pair(a: dict, b: dict, ok, among) -> str:
    seeds = [s for s in a if s in b and among(a[s]) and among(b[s])]
    both = sum(ok(a[s]) and ok(b[s]) for s in seeds)
    only_a = sum(ok(a[s]) and not ok(b[s]) for s in seeds)
    only_b = sum(ok(b[s]) and not ok(a[s]) for s in seeds)
    n = len(seeds)
    independent = (both + only_a) * (both + only_b) / n if n else 0.0
    return (f"{n} | {both} | {n - both - only_a - only_b} | {only_a} | {only_b} | {independent:.1f} | "
            f"{sign_test(only_a, only_b):.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="results folders evaluated on the same seeds")
    args = parser.parse_args()
    runs = {f.name: trials(f) for f in args.folders}
    print("| A | B | measure | seeds | both succeed | both fail | only A | only B | both, if independent | "
          "sign test p |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (na, a), (nb, b) in itertools.combinations(runs.items(), 2):
        print(f"| {na} | {nb} | whole task | " + pair(a, b, lambda t: t["success"], lambda t: True) + " |")
        print(f"| {na} | {nb} | grasp, both arrived | "
              + pair(a, b, lambda t: t["stage"] > GRASP, lambda t: t["stage"] >= GRASP) + " |")


if __name__ == "__main__":
    main()
