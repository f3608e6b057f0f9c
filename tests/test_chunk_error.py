"""Offline chunk error: which steps are queried, what each chunk is compared with, and the checkpoint's split."""

import json
import shutil

import numpy as np
import pytest

import chunk_error
from chunk_error import chunk_errors, validation_episodes
from cotrain import CheckpointError, EpisodeSet, load_policy, train
from episodes import ACTION_NAMES
from tests.test_cotrain import tiny_cfg, write_episodes


class Recall:
    """Knows every demonstration: looks its observation up by qpos and returns the next actions, plus `offset`;
    past the episode's end it returns nonsense, which must never be compared."""

    def __init__(self, data: EpisodeSet, chunk_size: int, offset: np.ndarray | None = None):
        self.data, self.chunk_size, self.queried = data, chunk_size, []
        self.offset = np.zeros(16) if offset is None else offset
        self.where = {q.tobytes(): (i, t) for i, qs in enumerate(data.qpos) for t, q in enumerate(qs)}

    def act(self, images: dict, qpos: np.ndarray) -> np.ndarray:
        i, t = self.where[qpos.tobytes()]
        self.queried.append((i, t))
        chunk = np.full((self.chunk_size, 16), 1e6)
        demo = self.data.action[i][t:t + self.chunk_size]
        chunk[:len(demo)] = demo + self.offset
        return chunk


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    mobile = write_episodes(root / "mobile", 4, 30, base=True, offset=0.0, seed0=100, task="mobile_synthetic",
                            cameras=("cam_high",))
    static = write_episodes(root / "static", 2, 20, base=False, offset=5.0, seed0=900, cameras=("cam_high",))
    return {"mobile": str(mobile), "static": str(static)}


def test_the_demonstrated_next_actions_score_zero_and_an_offset_scores_itself(data):
    episodes = EpisodeSet([data["mobile"]])
    # chunks of 12 from steps 0, 10, 20 of 30-step episodes: the last one runs past the end
    assert chunk_errors(Recall(episodes, 12), episodes, [0, 2], every=10)["arms"] == 0.0
    offset = np.zeros(16)
    offset[ACTION_NAMES.index("right_elbow")] = 0.1
    offset[ACTION_NAMES.index("base_angular")] = -0.4
    errors = chunk_errors(Recall(episodes, 12, offset), episodes, [0, 2], every=10)
    assert errors["per_dim"]["right_elbow"] == pytest.approx(0.1, abs=1e-6)
    assert errors["per_dim"]["left_elbow"] == 0.0
    assert errors["right arm"] == pytest.approx(0.1 / 6, abs=1e-6) and errors["left arm"] == 0.0
    assert errors["arms"] == pytest.approx(0.1 / 14, abs=1e-6)
    assert errors["base"] == pytest.approx(0.2, abs=1e-6)


def test_the_queried_steps_are_every_nth_in_the_window_of_the_episodes_asked_for(data):
    episodes = EpisodeSet([data["mobile"]])
    policy = Recall(episodes, 5)
    assert chunk_errors(policy, episodes, [1, 3], every=10)["queries"] == 6
    assert policy.queried == [(1, 0), (1, 10), (1, 20), (3, 0), (3, 10), (3, 20)]
    policy.queried.clear()
    assert chunk_errors(policy, episodes, [2], every=4, start=3, stop=12)["queries"] == 3
    assert policy.queried == [(2, 3), (2, 7), (2, 11)]
    with pytest.raises(ValueError, match="none from step 40 before their last"):
        chunk_errors(policy, episodes, [2], start=40)
    with pytest.raises(ValueError, match="--every"):
        chunk_errors(policy, episodes, [2], every=0)


def test_a_checkpoint_is_measured_on_the_episodes_it_held_out(data, tmp_path, capsys, monkeypatch):
    train(tiny_cfg(data, tmp_path / "run", cameras=["cam_high"], seed=3))
    ckpt = tmp_path / "run" / "policy_last.ckpt"
    policy = load_policy(ckpt)
    episodes, val = validation_episodes(policy)
    # the one episode training held out: the training log names how many trained
    assert len(val) == 1 and "(3 train, 1 val)" in capsys.readouterr().err
    out = tmp_path / "errors.json"
    monkeypatch.chdir(tmp_path)  # the results name the files relative to where it runs, not the machine's folders
    assert chunk_error.main([str(ckpt), "--every", "10", "--out", str(out)]) == 0
    row = json.loads(out.read_text())["runs"][0]
    assert row["ckpt"] == "run/policy_last.ckpt" and row["step"] == 6
    assert row["queries"] == 3 and row["episodes"] == [str(episodes.paths[val[0]])]  # data outside: as given
    assert row["arms"] > 0 and set(row["per_dim"]) == set(ACTION_NAMES)


def test_moved_or_other_data_and_no_held_out_episode_are_named(data, tmp_path, capsys):
    mobile = tmp_path / "mobile"
    shutil.copytree(data["mobile"], mobile)
    train(tiny_cfg({**data, "mobile": str(mobile)}, tmp_path / "run", cameras=["cam_high"]))
    ckpt = str(tmp_path / "run" / "policy_last.ckpt")
    moved = tmp_path / "moved"
    mobile.rename(moved)
    assert chunk_error.main([ckpt]) == 1
    err = capsys.readouterr().err
    assert ckpt in err and str(mobile) in err and "--data" in err
    assert chunk_error.main([ckpt, "--data", str(moved), "--every", "10"]) == 0
    other = write_episodes(tmp_path / "other", 4, 30, base=True, offset=0.0, seed0=500, cameras=("cam_high",))
    capsys.readouterr()
    assert chunk_error.main([ckpt, "--data", str(other)]) == 1
    assert str(other) in capsys.readouterr().err
    train(tiny_cfg(data, tmp_path / "all", cameras=["cam_high"], train_ratio=1.0))
    with pytest.raises(CheckpointError, match="train-ratio"):
        validation_episodes(load_policy(tmp_path / "all" / "policy_last.ckpt"))
