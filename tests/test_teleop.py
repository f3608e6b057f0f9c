"""Tests for teleop.py: the obs-before-action pairing, keeping and dropping episodes, pacing, errors, the CLI."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim_env
import teleop
from episodes import DT, Episode, EpisodeWriter, read_episode
from sim_env import SimEnv
from teleop import record_episode

REPO = Path(__file__).resolve().parents[1]
TINY = ["--image-size", "24", "32"]


class FakeRobot:
    """Observation k holds k everywhere; step() checks that its action was computed from the latest observation."""

    camera_names = ("cam_high",)

    def __init__(self, dt: float = DT, success: bool | None = True, fail_at: int | None = None):
        self.dt, self.success, self.fail_at = dt, success, fail_at
        self.k, self.seeds = -1, []

    def reset(self, seed=None):
        self.k = 0
        self.seeds.append(seed)
        return self._obs()

    def step(self, action):
        assert action[0] == 100 + self.k, "the action was not computed from the latest observation"
        if self.k == self.fail_at:
            raise RuntimeError("servo 7 stopped answering")
        self.k += 1
        return self._obs()

    def _obs(self) -> dict:
        v = np.full(14, self.k, np.float32)
        obs = {"qpos": v, "qvel": -v, "effort": 2 * v, "base_vel": np.zeros(2, np.float32),
               "images": {"cam_high": np.full((8, 8, 3), self.k % 256, np.uint8)}, "stage": self.k}
        if self.success is not None:  # the real robot cannot tell
            obs["success"] = self.success
        return obs


def policy_for(robot: FakeRobot):
    """Action k is 100 + k, computed from the observation the loop passes (which must be the latest)."""
    return lambda obs: np.full(16, 100 + obs["qpos"][0], np.float32)


def files_in(folder: Path) -> list[str]:
    """Every entry, hidden temporary files included."""
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "teleop.py", *map(str, args)], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


# -----------------------------------------------------------------------------
# the loop


def test_row_t_pairs_the_observation_before_action_t(tmp_path):
    robot = FakeRobot()
    with EpisodeWriter(tmp_path, robot.camera_names, compress=False) as writer:  # raw: frames compare exactly
        stats = record_episode(robot, policy_for(robot), writer, 12, seed=7)
    assert robot.seeds == [7] and robot.k == 12  # 13 observations for 12 actions; the last is not stored
    assert stats.steps == 12 and stats.success is True and stats.stage == 12
    with Episode(writer.path) as ep:
        np.testing.assert_array_equal(ep.qpos, np.repeat(np.arange(12.0), 14).reshape(12, 14))
        np.testing.assert_array_equal(ep.action, 100 + np.repeat(np.arange(12.0), 16).reshape(12, 16))
        assert [int(ep.image("cam_high", t)[0, 0, 0]) for t in (0, 5, 11)] == [0, 5, 11]


class NullWriter:
    def add(self, obs, action):
        pass


def test_realtime_paces_to_dt_and_sim_does_not():
    robot = FakeRobot(dt=0.01)
    paced = record_episode(robot, policy_for(robot), NullWriter(), 10, realtime=True)
    assert 0.095 <= paced.seconds < 0.5 and paced.hz <= 105
    assert paced.p99_period >= 0.009 and paced.overruns == 0
    fast = record_episode(robot, policy_for(robot), NullWriter(), 10)
    assert fast.seconds < 0.05 and fast.hz > 200


def test_robot_fault_mid_episode_leaves_nothing_on_disk(tmp_path):
    robot = FakeRobot(fail_at=5)
    with pytest.raises(RuntimeError, match="servo 7"), EpisodeWriter(tmp_path, robot.camera_names) as writer:
        record_episode(robot, policy_for(robot), writer, 20)
    assert files_in(tmp_path) == []


# -----------------------------------------------------------------------------
# sessions: which episodes are kept


def session_cfg(tmp_path, **kwargs) -> teleop.Config:
    return teleop.Config(sim=True, task="fake", out=str(tmp_path), **kwargs)


def test_a_failed_episode_is_dropped_and_the_next_seed_tried(tmp_path):
    robot = FakeRobot(success=False)
    session = teleop.record_session(robot, policy_for(robot), session_cfg(tmp_path, episodes=1, seed=3), 5,
                                    {"task": "fake"}, sim=True, realtime=False)
    assert robot.seeds == [3, 4, 5, 6, 7, 8, 9] and len(session.attempts) == 7  # 2 * 1 + 5 tries
    assert session.successes == 0 and session.files == [] and files_in(tmp_path) == []


def test_episodes_without_a_verdict_are_kept(tmp_path):
    robot = FakeRobot(success=None)  # the real robot: the operator decides, so every episode counts
    session = teleop.record_session(robot, policy_for(robot), session_cfg(tmp_path, episodes=2), 5,
                                    {"task": "fake"}, sim=False, realtime=False)
    assert session.successes == 2
    assert files_in(tmp_path) == ["config.json", "episode_0.hdf5", "episode_1.hdf5", "sessions.jsonl"]
    assert json.loads((tmp_path / "config.json").read_text())["episodes"] == 2  # how the folder was recorded
    with Episode(tmp_path / "episode_1.hdf5") as ep:
        assert ep.sim is False and "success" not in ep.attrs and "seed" not in ep.attrs


def test_cli_drops_failed_expert_episodes(tmp_path, capsys):
    out = tmp_path / "out"
    rc = teleop.main(["--sim", "--task", "transfer_cube", "--episodes", "1", "--max-tries", "2",
                      "--episode-len", "20", "--out", str(out), *TINY])  # 20 steps: too short to succeed
    assert rc == 1 and files_in(out) == []
    captured = capsys.readouterr()
    assert "0/2 attempts succeeded (2 failed)" in captured.out and "only 0 of 1" in captured.err


def test_cli_keeps_failed_expert_episodes_when_asked(tmp_path):
    rc = teleop.main(["--sim", "--task", "transfer_cube", "--episodes", "1", "--max-tries", "2", "--seed", "4",
                      "--episode-len", "20", "--keep-failed", "--out", str(tmp_path), *TINY])
    assert rc == 1  # still fewer successes than asked for
    assert files_in(tmp_path) == ["config.json", "episode_0.hdf5", "episode_1.hdf5", "sessions.jsonl"]
    for i in range(2):
        with Episode(tmp_path / f"episode_{i}.hdf5") as ep:
            assert len(ep) == 20 and ep.attrs["success"] is False and ep.attrs["seed"] == 4 + i
            assert ep.attrs["stage"] < 4 and ep.attrs["task"] == "transfer_cube"


# -----------------------------------------------------------------------------
# interruptions and errors


def sim_that_raises(exc: BaseException, seed: int, t: int):
    """A SimEnv whose step raises exc at step t of the episode with scene seed `seed`."""
    class FaultySim(SimEnv):
        def step(self, action):
            if self.seed == seed and self.t == t:
                raise exc
            return super().step(action)
    return FaultySim


def test_ctrl_c_drops_the_current_episode_and_keeps_finished_ones(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(teleop, "SimEnv", sim_that_raises(KeyboardInterrupt(), seed=1, t=5))
    rc = teleop.main(["--sim", "--task", "transfer_cube", "--episodes", "3", "--episode-len", "10",
                      "--keep-failed", "--out", str(tmp_path), *TINY])
    assert rc == 130 and files_in(tmp_path) == ["config.json", "episode_0.hdf5", "sessions.jsonl"]
    assert "interrupted" in capsys.readouterr().err


def test_robot_fault_in_a_session_leaves_no_file(tmp_path, monkeypatch):
    monkeypatch.setattr(teleop, "SimEnv", sim_that_raises(RuntimeError("physics exploded"), seed=0, t=3))
    with pytest.raises(RuntimeError, match="physics exploded"):
        teleop.main(["--sim", "--task", "transfer_cube", "--episodes", "1", "--episode-len", "10",
                     "--out", str(tmp_path), *TINY])
    assert files_in(tmp_path) == []


def test_unknown_task_is_named_with_the_valid_ones(tmp_path, capsys):
    rc = teleop.main(["--sim", "--task", "nope", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc != 0 and "'nope'" in err and "transfer_cube" in err and "insertion" in err
    assert not (tmp_path / "out").exists()


def test_output_folder_that_cannot_be_created(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    rc = teleop.main(["--sim", "--task", "transfer_cube", "--out", str(tmp_path / "file" / "out")])
    assert rc == 2 and "cannot create output folder" in capsys.readouterr().err


def test_real_robot_mode_without_a_robot_names_the_missing_port(tmp_path, capsys):
    config = tmp_path / "robot.json"
    config.write_text('{"follower_left": "%s"}' % (tmp_path / "ttyDXL_nowhere"))
    assert teleop.main(["--task", "t", "--out", str(tmp_path / "out"), "--config", str(config)]) == 1
    err = capsys.readouterr().err
    assert "follower_left arm" in err and "ttyDXL_nowhere" in err
    assert not (tmp_path / "out").exists()  # a robot that failed to start leaves no empty folder behind


# -----------------------------------------------------------------------------
# the command line, end to end


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("teleop") / "transfer_cube"
    result = run_cli("--sim", "--task", "transfer_cube", "--episodes", "2", "--out", out, "--seed", "0", *TINY)
    return out, result


def test_cli_records_successful_episodes(recorded):
    out, result = recorded
    assert result.returncode == 0, result.stderr
    assert files_in(out) == ["config.json", "episode_0.hdf5", "episode_1.hdf5", "sessions.jsonl"]
    assert "2/2 attempts succeeded" in result.stdout and "bytes" in result.stdout
    check = subprocess.run([sys.executable, "episodes.py", "check", out], cwd=REPO, capture_output=True,
                           text=True, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr
    for seed in range(2):
        with Episode(out / f"episode_{seed}.hdf5") as ep:
            assert ep.sim is True and ep.compressed is True and ep.image_shape == (24, 32, 3)
            assert ep.attrs["seed"] == seed and ep.attrs["success"] is True and ep.attrs["stage"] == 4
            assert ep.attrs["task"] == "transfer_cube" and ep.attrs["layout"] == "static" and len(ep) == 400


def test_cli_episode_replays_the_expert(recorded):
    """Row 0 is the reset observation, and action t is what the expert produced at step t."""
    out, _ = recorded
    env = SimEnv("transfer_cube", cameras=())  # no rendering: cameras do not change the physics
    try:
        obs = env.reset(0)
        expert = []
        for _ in range(env.episode_len):
            expert.append(env.expert())
            env.step(expert[-1])
    finally:
        env.close()
    with Episode(out / "episode_0.hdf5") as ep:
        np.testing.assert_array_equal(ep.qpos[0], obs["qpos"])
        np.testing.assert_array_equal(ep.action, np.array(expert, np.float32))


def test_sim_base_label_is_the_measured_velocity_and_lags_by_the_base_delay(tmp_path):
    """As on the robot, base_action is the base's measured velocity: the command BASE_DELAY steps earlier."""
    assert teleop.main(["--sim", "--task", "open_drawer", "--episodes", "1", "--seed", "2", "--out", str(tmp_path),
                        *TINY]) == 0
    env = SimEnv("open_drawer", cameras=())
    try:
        obs, commands, measured = env.reset(2), [], []
        for _ in range(env.episode_len):
            commands.append(env.expert())
            measured.append(obs["base_vel"])
            obs = env.step(commands[-1])
    finally:
        env.close()
    commands, measured = np.array(commands, np.float32), np.array(measured)
    with Episode(tmp_path / "episode_0.hdf5") as ep:
        assert ep.attrs["base_label"] == "measured"
        np.testing.assert_array_equal(ep.action[:, :14], commands[:, :14])  # the arms: what was sent
        np.testing.assert_array_equal(ep.action[:, 14:], measured)
        label = ep.action[:, 14:]
    assert np.abs(label - commands[:, 14:]).max() > 0.05  # the base lags: not the command
    errors = [np.abs(label[d:] - commands[:len(label) - d, 14:]).mean() for d in range(20)]
    assert int(np.argmin(errors)) == sim_env.BASE_DELAY


def test_cli_records_only_the_cameras_asked_for_and_the_same_episode(recorded, tmp_path, capsys):
    """--cameras renders fewer cameras, not another episode: the frames it keeps and the actions are identical."""
    out, _ = recorded
    assert teleop.main(["--sim", "--task", "transfer_cube", "--episodes", "1", "--seed", "0", "--out",
                        str(tmp_path), "--cameras", "cam_high", *TINY]) == 0
    full, high = read_episode(out / "episode_0.hdf5"), read_episode(tmp_path / "episode_0.hdf5")
    assert list(high["images"]) == ["cam_high"] and len(full["images"]) == 3
    np.testing.assert_array_equal(high["images"]["cam_high"], full["images"]["cam_high"])
    np.testing.assert_array_equal(high["action"], full["action"])
    with pytest.raises(SystemExit):
        teleop.parse_args(["--cameras", "cam_high"])  # the robot records the cameras its configuration names
    assert "--cameras picks the sim's cameras" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--park-push", "0", "0.05", "0"], "--park-push is 3 values >= 0 for the sim's scripted expert"),  # robot
    (["--sim", "--leaders", "--park-push", "0", "0.05", "0"], "with --leaders"),  # no expert to push
    (["--sim", "--park-push", "0", "-0.05", "0"], "--park-push is 3 values >= 0"),
    (["--sim", "--park-error", "0", "-0.05", "0"], "--park-error is 3 values >= 0"),
    (["--drive-push", "0.05", "0.1", "0.15"], "--drive-push is 3 values >= 0 for the sim's scripted expert"),
    (["--sim", "--leaders", "--drive-push", "0.05", "0.1", "0.15"], "with --leaders"),
    (["--sim", "--drive-push", "0.05", "-0.1", "0.15"], "--drive-push is 3 values >= 0"),
])
def test_parking_settings_are_for_the_sims_expert_only(args, message, capsys):
    with pytest.raises(SystemExit):
        teleop.parse_args(args)
    assert message in capsys.readouterr().err
    cfg = teleop.parse_args(["--sim", "--park-push", "0.02", "0.08", "0.1", "--drive-push", "0.05", "0.1", "0.15"])
    assert cfg.park_push == (0.02, 0.08, 0.1) and cfg.park_error is None and cfg.drive_push == (0.05, 0.1, 0.15)


def test_a_later_session_must_record_the_folders_configuration_on_new_scenes(tmp_path, capsys):
    out = tmp_path / "data"
    args = ["--sim", "--task", "transfer_cube", "--episodes", "1", "--out", str(out), *TINY]
    assert teleop.main(args) == 0
    config = (out / "config.json").read_text()
    capsys.readouterr()
    # another image size: these episodes would not be one dataset with the first
    assert teleop.main([*args, "--image-size", "30", "40"]) == 2
    err = capsys.readouterr().err
    assert f"{out} holds episodes recorded otherwise" in err and "--image-size 30 40 (it has 24 32)" in err
    # the same scenes again: refused, naming the seed to start from
    assert teleop.main(args) == 2
    assert "already holds scene seeds 0; attempts from --seed 0 would record 1 scene again: pass --seed 1" in \
        capsys.readouterr().err
    assert files_in(out) == ["config.json", "episode_0.hdf5", "sessions.jsonl"]  # nothing written by either
    assert teleop.main([*args, "--seed", "1"]) == 0
    assert (out / "config.json").read_text() == config  # still the folder's, the first session's
    sessions = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    assert [s["seed"] for s in sessions] == [0, 1] and "git_commit" in sessions[1]["provenance"]
    recorded = json.loads(config)
    assert recorded["image_codec"] == "png" and recorded["episode_len"] > 0 and recorded["max_tries"] == 7


@pytest.mark.parametrize("flags,expected", [(["--sim", "--min-hz", "20"], "--min-hz: only for the robot"),
                                            (["--sim", "--on-fault", "discard"], "--on-fault: only for the robot"),
                                            (["--seed", "3"], "--seed: only for --sim"),
                                            (["--image-size", "60", "80"], "--image-size: only for --sim"),
                                            (["--episodes", "0"], "argument --episodes: must be at least 1")])
def test_flags_of_the_other_mode_are_refused(flags, expected, capsys):
    with pytest.raises(SystemExit) as exit_:
        teleop.parse_args(flags)
    assert exit_.value.code == 2 and expected in capsys.readouterr().err
