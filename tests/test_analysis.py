import json
import re
from pathlib import Path

import numpy as np
import pytest

import analysis
from evaluate import ChunkExecutor
from sim_env import SimEnv

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
RECIPE, TABLE1 = RESULTS / "open_drawer_recipe", RESULTS / "table1"
RECIPE_20K = "open_drawer_{}_width32_dec1_qpos_noise_20k_fp32_s{}"


def write_results(path: Path, trials: list[dict]) -> Path:
    """A results.json as evaluate.py writes one, with the keys analysis.py reads."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"mode": "policy", "task": "open_drawer", "trials": trials}))
    return path


def staged(seeds, stages) -> list[dict]:
    return [{"seed": s, "stage": st, "success": st == 4} for s, st in zip(seeds, stages, strict=True)]


def table_rows(text: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|") and "---" not in line][1:]


# -----------------------------------------------------------------------------
# paired


def test_sign_test_on_splits_counted_by_hand():
    assert analysis.sign_test(0, 0) == 1.0  # no discordant seeds: no evidence either way
    assert analysis.sign_test(1, 1) == 1.0
    assert analysis.sign_test(5, 0) == pytest.approx(2 / 32)  # 5 of 5 one way: 2 * (1/2)^5
    assert analysis.sign_test(0, 5) == pytest.approx(2 / 32)
    assert analysis.sign_test(3, 1) == pytest.approx(2 * (1 + 4) / 16)  # C(4,0) + C(4,1) of 2^4, both tails
    assert analysis.sign_test(10, 0) == pytest.approx(2 / 1024)
    assert analysis.sign_test(6, 5) == 1.0


def test_p_values_keep_two_decimals_and_one_digit_below_a_hundredth():
    assert analysis.format_p(0.3489) == "0.35" and analysis.format_p(1.0) == "1.00"
    assert analysis.format_p(0.0026) == "0.003" and analysis.format_p(2e-7) == "2e-07"


def test_pairing_counts_seed_by_seed_over_both_result_files(tmp_path, capsys):
    # seeds 0-4 in results.json, 5-9 in more_seeds/; run A also has seed 10, which B lacks (left out)
    a, b = tmp_path / "A", tmp_path / "B"
    a_stages, b_stages = [4, 4, 4, 1, 1, 0, 2, 4, 1, 4], [4, 1, 4, 4, 1, 1, 4, 0, 2, 4]
    write_results(a / "results.json", staged(range(5), a_stages[:5]))
    write_results(a / "more_seeds" / "results.json", staged(range(5, 11), a_stages[5:] + [4]))
    write_results(b / "results.json", staged(range(5), b_stages[:5]))
    write_results(b / "more_seeds" / "results.json", staged(range(5, 10), b_stages[5:]))
    runs = {"A": analysis.load_trials(a), "B": analysis.load_trials(b)}
    assert sorted(runs["A"]) == list(range(11))

    whole = analysis.pair_counts(runs["A"], runs["B"], lambda t: t["success"])
    # successes: A on 0 1 2 7 9, B on 0 2 3 6 9
    assert whole == {"seeds": 10, "both": 3, "neither": 3, "only_a": 2, "only_b": 2, "independent": 2.5, "p": 1.0}

    assert analysis.main(["paired", str(a), str(b)]) == 0
    rows = table_rows(capsys.readouterr().out)
    assert rows[0] == ["A", "B", "whole task", "10", "3", "3", "2", "2", "2.5", "1.00"]
    # the grasp on the 8 seeds both reached (A never arrived on 5, B on 7): both 0 2 6 9, A alone 1, B alone
    # 3 and 8, neither 4; independent coins: 5 * 6 / 8
    assert rows[1] == ["A", "B", "grasp, both arrived", "8", "4", "1", "1", "2", "3.8", "1.00"]


def test_paired_names_what_it_cannot_compare(tmp_path, capsys):
    write_results(tmp_path / "A" / "results.json", staged([0], [4]))
    (tmp_path / "empty").mkdir()
    assert analysis.main(["paired", str(tmp_path / "A")]) == 1
    assert "two run folders" in capsys.readouterr().err
    assert analysis.main(["paired", str(tmp_path / "A"), str(tmp_path / "empty")]) == 1
    assert "empty: no results.json" in capsys.readouterr().err


def test_paired_reproduces_the_committed_table_and_the_counts_table1_cites():
    folders = [RECIPE / "open_drawer_cotrain_width32_dec1_qpos_noise_fp32_s0", TABLE1 / RECIPE_20K.format("cotrain", 0),
               RECIPE / "open_drawer_cotrain_16k_s0", RECIPE / "open_drawer_cotrain_drive_push_s0"]
    table = analysis.paired_table({f.name: analysis.load_trials(f) for f in folders})
    assert table == (TABLE1 / RECIPE_20K.format("cotrain", 0) / "paired_seeds.md").read_text().strip()

    def whole(how_a, how_b, seed):
        a, b = (analysis.load_trials(TABLE1 / RECIPE_20K.format(h, seed)) for h in (how_a, how_b))
        return analysis.pair_counts(a, b, lambda t: t["success"])

    # results/table1/README.md: mobile-only seed 0 wins 24 scenes against 17 (p 0.35); co-trained seed 1
    # 36 against 14 (p 0.003); co-trained seed 1 over seed 0 31 against 15 (p 0.03)
    seed0 = whole("cotrain", "mobile_only", 0)
    assert (seed0["only_b"], seed0["only_a"], analysis.format_p(seed0["p"])) == (24, 17, "0.35")
    seed1 = whole("cotrain", "mobile_only", 1)
    assert (seed1["only_a"], seed1["only_b"], analysis.format_p(seed1["p"])) == (36, 14, "0.003")
    assert f"{seed1['independent']:.1f}" == "34.8"
    a, b = (analysis.load_trials(TABLE1 / RECIPE_20K.format("cotrain", s)) for s in (0, 1))
    seeds = analysis.pair_counts(a, b, lambda t: t["success"])
    assert (seeds["only_b"], seeds["only_a"], analysis.format_p(seeds["p"])) == (31, 15, "0.03")


# -----------------------------------------------------------------------------
# park-vs-scene


def test_the_layout_fit_recovers_a_stop_error_made_from_the_layout(tmp_path, capsys):
    env = SimEnv("open_drawer", cameras=())
    trials = []
    for seed in range(100000, 100012):
        cab_y, cab_yaw, start_yaw = analysis.scene_layout(env, seed)
        across = -0.5 * cab_y + 0.3 * cab_yaw + 0.2 * start_yaw + 0.01
        trials.append({"seed": seed, "park": {"navigated": True, "settled": True, "across_m": across}})
    env.close()
    layouts = {t["seed"]: t["park"]["across_m"] for t in trials}
    assert len(set(np.round(list(layouts.values()), 6))) == len(layouts)  # the scenes differ
    trials += [{"seed": 100012, "park": {"navigated": False}}, {"seed": 100013}]  # no stop: left out
    path = write_results(tmp_path / "results.json", trials)
    assert analysis.main(["park-vs-scene", str(path)]) == 0
    assert table_rows(capsys.readouterr().out) == [[str(path), "12", "-0.50", "0.30", "0.20", "1.00"]]


def test_park_vs_scene_reproduces_the_rows_of_the_width48_notes():
    d = RECIPE / "open_drawer_cotrain_width48_qpos_noise_fp32_s0"
    rows = table_rows(analysis.park_vs_scene_table([str(d / "results.json"),
                                                    str(TABLE1 / "open_drawer_mobile_only_s1" / "results.json")]))
    # the notes' table: width 48 (41 stops) -0.83 0.82 0.68 0.99; mobile-only seed 1 (50) -0.13 0.13 0.07 0.42
    assert [r[1:] for r in rows] == [["41", "-0.83", "0.82", "0.68", "0.99"], ["50", "-0.13", "0.13", "0.07", "0.42"]]
    notes = (d / "README.md").read_text()
    assert "| width 48, qpos noise, seeds 100000-100049 (41) | -0.83 | 0.82 | 0.68 | 0.99 |" in notes


# -----------------------------------------------------------------------------
# grasp-misses


def test_a_hand_is_told_by_how_close_it_came():
    assert analysis.hand_kind([0.5, 0.5, 0.5], touched=True) == "touched"  # touching wins, however far its best
    assert analysis.hand_kind([0.009, 0.012, 0.0], touched=False) == "near"  # 1.5 cm exactly
    assert analysis.hand_kind([0.0, 0.016, 0.0], touched=False) == "missed"
    assert analysis.hand_kind([0.0, 0.0, -0.04], touched=False) == "missed"
    assert analysis.hand_kind([0.03, 0.03, 0.0], touched=False) == "elsewhere"  # 4.2 cm


def hands(left, right):
    return {"left": {"closest_m": left[1], "kind": left[0]}, "right": {"closest_m": right[1], "kind": right[0]}}


TOUCH, NEAR, MISS = ("touched", [0, 0, 0]), ("near", [0.01, 0, 0]), ("missed", [0.02, 0, 0])


def far(y):
    return ("elsewhere", [0.0, y, 0.0])


SYNTHETIC_MISSES = [
    {"seed": 1, "stage": 1, "hands": hands(TOUCH, far(0.06))},
    {"seed": 2, "stage": 1, "hands": hands(far(0.08), TOUCH)},
    {"seed": 3, "stage": 1, "hands": hands(TOUCH, TOUCH)},
    {"seed": 4, "stage": 1, "hands": hands(MISS, TOUCH)},
    {"seed": 5, "stage": 1, "hands": hands(NEAR, TOUCH)},
    {"seed": 6, "stage": 1, "hands": hands(far(0.10), far(0.12))},  # neither touched: two far hands
    {"seed": 7, "stage": 1, "hands": hands(MISS, NEAR)},            # neither touched
    {"seed": 8, "stage": 4, "hands": hands(NEAR, NEAR)},            # grasped: not a failure
    {"seed": 9, "stage": 0, "hands": {"left": None, "right": None}},  # never arrived
]
INSIDE = {1: True, 2: False, 6: True}  # where the base stopped, in the evaluation's record


def write_evaluation(folder: Path) -> Path:
    trials = [{"seed": r["seed"], "stage": r["stage"], "success": r["stage"] == 4,
               "park": {"navigated": r["stage"] > 0, "inside_demonstrated": INSIDE.get(r["seed"], False)}}
              for r in SYNTHETIC_MISSES]
    write_results(folder / "results.json", trials[:5])
    write_results(folder / "more_seeds" / "results.json", trials[5:])
    return folder


def test_failed_grasps_are_counted_by_where_the_two_hands_got(tmp_path):
    s = analysis.miss_summary(SYNTHETIC_MISSES, analysis.load_trials(write_evaluation(tmp_path / "eval")))
    assert (s["trials"], s["never_arrived"], s["grasped"], s["failed"]) == (9, 1, 1, 7)
    assert list(s["rows"].values()) == [2, 1, 1, 1, 2]  # the notes' rows, "neither touched" last
    assert s["elsewhere_from_inside"] == 3  # four far hands: seed 1's and both of seed 6's stopped inside
    assert s["medians"]["elsewhere"] == {"hands": 4, "median_cm": [0.0, 9.0, 0.0]}
    assert s["medians"]["missed"]["hands"] == 2 and s["medians"]["near"]["hands"] == 2  # seed 8's: not failed
    with pytest.raises(ValueError, match=r"no trial of seeds \[6\]"):  # another evaluation's trials
        analysis.miss_summary(SYNTHETIC_MISSES, {1: {"park": {}}, 2: {"park": {}}})


def test_grasp_misses_summarizes_a_record_end_to_end(tmp_path, capsys):
    misses = tmp_path / "misses.json"
    misses.write_text(json.dumps(SYNTHETIC_MISSES))
    args = ["grasp-misses", "--misses", str(misses), "--results", str(write_evaluation(tmp_path / "eval"))]
    assert analysis.main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("9 trials: 1 never reached the cabinet, 1 grasped, 7 failed the grasp (of 8 that arrived)")
    rows = dict(r for r in table_rows(out))
    assert rows["one hand touched its handle, the other reached somewhere else (more than 4 cm off)"] == "2"
    assert rows["neither touched"] == "2"
    assert rows["hands more than 4 cm off: from stops inside the demonstrations' range"] == "3 of 4"
    assert rows["hands elsewhere: their closest approach, median (x, y, z)"] == "(0.0, 9.0, 0.0) cm, 4 hands"
    assert analysis.main(["grasp-misses", "--ckpt", "policy.ckpt"]) == 1  # a rerun must be written somewhere
    assert "--out" in capsys.readouterr().err


def test_grasp_misses_reproduces_the_16k_notes_table():
    notes = (RECIPE / "open_drawer_cotrain_16k_s0" / "README.md").read_text()
    # the notes' table: (label, 12,000 steps, 16,000 steps)
    for label, at12, at16 in [
            ("one hand touched its handle, the other reached somewhere else (more than 4 cm off)", "13", "11"),
            ("both hands touched their handles, but never both at once", "11", "9"),
            ("one touched, the other missed by 1.5 to 4 cm", "10", "0"),
            ("one touched, the other missed by under 1.5 cm", "4", "1"),
            ("neither touched", "2", "8"),
            ("hands more than 4 cm off: from stops inside the demonstrations' range", "6 of 16", "21 of 27")]:
        assert f"| {label} | {at12} | {at16} |" in notes
    runs = {12000: RECIPE / "open_drawer_cotrain_drive_push_s0", 16000: RECIPE / "open_drawer_cotrain_16k_s0"}
    for steps, run in runs.items():
        records = json.loads((RECIPE / "open_drawer_cotrain_16k_s0" / f"misses_{steps}_steps.json").read_text())
        s = analysis.miss_summary(records, analysis.load_trials(run))
        rows = list(s["rows"].values()) + [f"{s['elsewhere_from_inside']} of {s['medians']['elsewhere']['hands']}"]
        expected = {12000: [13, 11, 10, 4, 2, "6 of 16"], 16000: [11, 9, 0, 1, 8, "21 of 27"]}[steps]
        assert rows == expected
        assert (s["failed"], s["trials"] - s["never_arrived"]) == {12000: (40, 100), 16000: (29, 91)}[steps]
        median = {12000: [4.2, 0.3, 1.1], 16000: [2.1, 7.3, 0.4]}[steps]
        assert s["medians"]["elsewhere"]["median_cm"] == median
        assert f"({', '.join(map(str, median))}) cm" in notes


class Expert:
    """The scripted expert as a policy: each query's chunk is its next action, repeated (with the tiny chunk
    of 10 and the base delay of 9 the policy is queried every step, so it executes the expert's own path)."""
    chunk_size = 10

    def __init__(self, env):
        self.env = env

    def act(self, images, qpos):
        return np.tile(self.env.expert(), (self.chunk_size, 1))


def test_a_trial_records_each_hand_at_its_handle_the_way_the_expert_grasps():
    env = SimEnv("open_drawer", cameras=())
    try:
        record = analysis.miss_trial(env, Expert(env), ChunkExecutor(10, None, False, 9), 100000, env.episode_len)
    finally:
        env.close()
    assert record["seed"] == 100000 and record["stage"] == 4  # the expert does the whole task
    for side in analysis.SIDES:  # and closes each hand within a centimetre of its handle's grip point
        assert np.linalg.norm(record["hands"][side]["closest_m"]) < 0.01, record


def test_grasp_misses_reruns_a_checkpoint_and_writes_its_record(tmp_path, capsys):
    from tests.test_evaluate import untrained_checkpoint

    ckpt = untrained_checkpoint(tmp_path / "policy.ckpt", "open_drawer")
    out = tmp_path / "misses.json"
    args = ["grasp-misses", "--ckpt", str(ckpt), "--seeds", "100000", "100002", "--episode-len", "20",
            "--out", str(out)]
    assert analysis.main(args) == 0
    records = json.loads(out.read_text())
    assert records == [{"seed": s, "stage": 0, "hands": {"left": None, "right": None}} for s in (100000, 100001)]
    assert capsys.readouterr().out.startswith("2 trials: 2 never reached the cabinet")


# -----------------------------------------------------------------------------
# results/ as committed: every folder reachable from results/README.md, every link resolving

LINK = re.compile(r"\]\(([^)\s]+)\)")
QUOTED_PATH = re.compile(r"`((?:\.\./|results/)[^`\s]*)`")
ROOT_PATH = re.compile(r"(?<![\w./$-])(results/[\w./-]*\w)")


def broken_links(root: Path) -> list[str]:
    """Every path in the Markdown and command.sh files under root/results that does not exist: Markdown links
    and quoted ../ paths resolved against the file's folder, results/ paths against the repository root."""
    bad = []
    for f in sorted((root / "results").rglob("*")):
        if f.suffix not in (".md", ".sh"):
            continue
        text = f.read_text()
        refs = [(t, root) for t in ROOT_PATH.findall(text)]
        if f.suffix == ".md":
            refs += [(t, f.parent) for t in LINK.findall(text) if not re.match(r"[a-z]+:|#", t)]
            refs += [(t, f.parent if t.startswith("..") else root) for t in QUOTED_PATH.findall(text)]
        bad += [f"{f.relative_to(root)}: {t}" for t, base in refs if not (base / t.split("#")[0]).exists()]
    return bad


def test_the_link_check_finds_a_link_left_pointing_at_a_folder_that_moved(tmp_path):
    run = tmp_path / "results" / "group" / "run"
    run.mkdir(parents=True)
    (run / "results.md").write_text("table")
    (tmp_path / "results" / "README.md").write_text("[run](group/run/results.md), `results/group/run/`")
    assert broken_links(tmp_path) == []
    (run / "README.md").write_text("as in [`../other`](../other/README.md) and `../old_run`; see results/old\n")
    (run / "command.sh").write_text("python analysis.py paired results/group/run results/gone\n")
    assert broken_links(tmp_path) == ["results/group/run/README.md: results/old",
                                      "results/group/run/README.md: ../other/README.md",
                                      "results/group/run/README.md: ../other",
                                      "results/group/run/README.md: ../old_run",
                                      "results/group/run/command.sh: results/gone"]


def test_every_link_and_path_in_the_committed_results_resolves():
    assert broken_links(ROOT) == []


def test_the_index_and_each_group_readme_link_every_folder_below_them():
    """A reader walks results/README.md to a group and the group's README to each of its runs."""
    def linked(readme: Path) -> set[str]:
        here = readme.parent.resolve()
        targets = {(here / t.split("#")[0]).resolve() for t in LINK.findall(readme.read_text())}
        return {p.relative_to(here).parts[0] for p in targets if here in p.parents}

    groups = {p.name for p in RESULTS.iterdir() if p.is_dir()}
    assert linked(RESULTS / "README.md") >= groups
    for group in groups:
        runs = {p.name for p in (RESULTS / group).iterdir() if p.is_dir()}
        assert linked(RESULTS / group / "README.md") >= runs, group
    assert not list(RESULTS.rglob("*.py")), "analyses belong in analysis.py, not in results/"
