"""The paper's comparison tables, from evaluation results: one row per trained policy, each sub-task and the
whole task as columns (cells as evaluate.py writes them: rate, successes/attempts, 95% Wilson interval).

    python tables.py results/table2                        # every results.json below the folder(s)
    python tables.py results/table2 results/table1/RUN/results.json  # and a run kept elsewhere
    python tables.py results/table2 --out results/table2/README.md

Table 2 of the paper compares policy classes (ACT, Diffusion Policy, VINN), each co-trained and not; Table 1
is the same comparison for one class. A row is told apart by the policy kind, its co-training (static prob)
and its training seed, read from results.json; training minutes come from the times.json beside it
(sim_pipeline.sh writes both), inference milliseconds per query from the evaluation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from evaluate import success_cell

POLICY_NAMES = {"act": "ACT", "diffusion": "Diffusion Policy", "vinn": "VINN + chunking"}


def load_run(path: Path) -> dict:
    """One evaluation's row: what was trained, how it did, what it cost."""
    try:
        results = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable results.json ({e})") from None
    if results.get("mode") != "policy" or "stages" not in results:
        raise ValueError(f"{path}: not a policy evaluation in sim (mode {results.get('mode')!r})")
    training = results["policy"].get("training") or {}
    times = path.with_name("times.json")
    train_s = json.loads(times.read_text()).get("train_s") if times.exists() else None
    return {"path": str(path.parent), "task": results["task"], "kind": results["policy"]["kind"],
            "static_prob": training.get("static_prob"), "seed": training.get("seed"),
            "steps": results["policy"]["step"], "stages": results["stages"], "whole_task": results["whole_task"],
            "train_min": None if train_s is None else train_s / 60,
            "ms_per_query": (results.get("latency") or {}).get("mean_ms")}


def find_runs(dirs: Sequence[str | os.PathLike]) -> list[dict]:
    """Every results.json below the folders, and the results.json files named themselves (only those: a run's
    folder may hold other evaluations of the same policy, on more seeds or its training scenes)."""
    dirs = [Path(d) for d in dirs]
    missing = [str(d) for d in dirs if not d.exists()]
    if missing:
        raise ValueError(f"not found: {', '.join(missing)} (expected a folder of runs or a results.json)")
    paths = sorted({p for d in dirs for p in ([d] if d.is_file() else d.rglob("results.json"))})
    if not paths:
        raise ValueError(f"no results.json under {', '.join(map(str, dirs))}")
    return [load_run(p) for p in paths]


def _co_training(p: float | None) -> str:
    return "?" if p is None else "no" if p == 0 else f"yes ({p:g})"


def comparison_table(runs: Sequence[dict], root: Path | None = None) -> str:
    """Markdown: a table per task, its rows in the order ACT, Diffusion, VINN, then co-trained first."""
    order = list(POLICY_NAMES)
    out = []
    for task in sorted({r["task"] for r in runs}):
        rows = sorted((r for r in runs if r["task"] == task),
                      key=lambda r: (order.index(r["kind"]) if r["kind"] in order else len(order),
                                     -(r["static_prob"] or 0), r["seed"] or 0, r["steps"]))
        names = [s["name"] for s in rows[0]["stages"]]
        if any([s["name"] for s in r["stages"]] != names for r in rows):
            raise ValueError(f"{task}: the runs' sub-tasks differ; evaluate them with the same stages")
        out += [f"### {task}", "",
                "| policy | co-trained | seed | steps | " + " | ".join(names) + " | *Whole task* | training min "
                "| ms/query | run |",
                "|---" * (len(names) + 8) + "|"]
        for r in rows:
            link = os.path.relpath(r["path"], root) if root else r["path"]
            cost = [f"{r['train_min']:.0f}" if r["train_min"] is not None else "-",
                    f"{r['ms_per_query']:.0f}" if r["ms_per_query"] is not None else "-"]
            out.append(f"| {POLICY_NAMES.get(r['kind'], r['kind'])} | {_co_training(r['static_prob'])} | "
                       f"{'-' if r['seed'] is None else r['seed']} | {r['steps']} | "
                       + " | ".join(success_cell(s) for s in r["stages"]) + f" | **{success_cell(r['whole_task'])}** | "
                       + " | ".join(cost) + f" | [{Path(r['path']).name}]({link}/results.md) |")
        out.append("")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dirs", nargs="+", metavar="DIR",
                   help="folders searched for results.json (recursively), or results.json files themselves")
    p.add_argument("--out", metavar="FILE", help="write the Markdown there (and the rows as JSON beside it)")
    args = p.parse_args(argv)
    try:
        runs = find_runs(args.dirs)
        text = comparison_table(runs, Path(args.out).parent if args.out else None)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(text)
    if args.out:
        out = Path(args.out)
        for path, body in ((out, text + "\n"), (out.with_suffix(".json"), json.dumps(runs, indent=1) + "\n")):
            tmp = path.with_name(f".{path.name}.tmp")
            tmp.write_text(body)
            os.replace(tmp, path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
