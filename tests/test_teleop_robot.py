"""teleop.py on the real-robot path, against a whole emulated Mobile ALOHA (tests/emulators.EmulatedRig):
recording with the leaders and the backdriven base, faults mid-episode, replay, parking, and the real leaders
driving the sim."""

import os
import re
import time

import numpy as np
import pytest

import dynamixel
import robot
import teleop
from episodes import Episode, check_episode, find_episodes
from tests.emulators import EmulatedRig, cameras_opened

START = np.array([*robot.START_ARM_POSE, 0.5] * 2)
FREQS = np.linspace(0.6, 1.4, 14)


def leaders(t: float) -> np.ndarray:
    """Every leader joint on its own sine around the start pose; grippers from closed (squeezed to begin) to 0.85."""
    q = START + 0.3 * np.sin(2 * np.pi * FREQS * t)
    q[[6, 13]] = 0.45 - 0.4 * np.cos(2 * np.pi * FREQS[[6, 13]] * t)
    return q


def base(t: float) -> tuple[float, float]:
    """The operator pushes forward with a slight turn, then turns on the spot."""
    return (0.3, -0.2) if t < 0.5 else (0.0, 0.4)


@pytest.fixture
def rig(tmp_path):
    (tmp_path / "rig").mkdir()
    with EmulatedRig(tmp_path / "rig") as r:
        yield r


def teleop_cli(rig, tmp_path, *args) -> int:
    """teleop.py on the rig. No episode is re-recorded for a slow loop (--min-hz 0) unless `args` ask for it: how
    fast the loop runs is the machine's (bench.py measures it), and a loaded machine runs it below 30 Hz."""
    config = rig.write_config(tmp_path / "robot.json")
    return teleop.main(["--task", "wipe", "--out", str(tmp_path / "out"), "--config", str(config), "--min-hz", "0",
                        *map(str, args)])


def episode_files(tmp_path) -> list:
    out = tmp_path / "out"
    return find_episodes(out) if out.exists() and any(out.glob("*.hdf5")) else []


@pytest.mark.parametrize("source", ["tracer", "wheels"])
def test_teleop_records_leaders_and_the_backdriven_base(tmp_path, source, capsys):
    with EmulatedRig(tmp_path, base_velocity=source) as rig:
        rig.operate(leaders, base)
        assert teleop_cli(rig, tmp_path, "--episodes", 2, "--episode-len", 60) == 0
        out = capsys.readouterr()
        assert "2/2 attempts succeeded" in out.out and "cam_high" in out.out
        assert out.err.count("episode: 60 steps at ") == 2 and "over 20 ms)" in out.err  # timing per episode
        assert set(rig.tracer.commands) <= {(0.0, 0.0)}  # the base was only listened to (and stopped on close)
        paths = episode_files(tmp_path)
        assert [p.name for p in paths] == ["episode_0.hdf5", "episode_1.hdf5"]
        for path in paths:
            assert check_episode(path) == []
            with Episode(path) as ep:
                assert len(ep) == 60 and ep.sim is False and ep.attrs["task"] == "wipe"
                assert ep.attrs["layout"] == "mobile" and "partial" not in ep.attrs
                action, qpos, base_action = ep.action, ep.qpos, ep.base_action
                assert ep.image_shape == (48, 64, 3)
            joints = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]
            assert action[:, joints].std(axis=0).min() > 0.05  # the leaders really moved
            # rows pair each observation with the action that followed it: the emulated servos take a goal at
            # once, so observation t+1 shows action t (an off-by-one row in the recorder breaks this: the leaders
            # move more than 2 mrad a step). A row or two may read a step late on a busy machine.
            paired = np.all(np.abs(qpos[1:, joints] - action[:-1, joints]) < 2e-3, axis=1)
            shifted = np.all(np.abs(qpos[1:, joints] - action[1:, joints]) < 2e-3, axis=1)
            assert paired.mean() > 0.9 and shifted.mean() < 0.5, (paired.mean(), shifted.mean())
            grip_q, grip_a = qpos[1:, [6, 13]], action[:-1, [6, 13]]
            assert np.abs(grip_q - grip_a).max() < 0.15  # finger position vs servo angle normalization
            assert min(np.corrcoef(grip_q[:, i], grip_a[:, i])[0, 1] for i in range(2)) > 0.95
            # base_action is the base's measured motion: the push, in order, then the turn
            phase1 = np.all(np.abs(base_action - (0.3, -0.2)) < 0.01, axis=1)
            phase2 = np.all(np.abs(base_action - (0.0, 0.4)) < 0.01, axis=1)
            assert (phase1 | phase2).mean() > 0.9 and phase1.sum() > 15 and phase2.sum() > 15
            assert np.flatnonzero(phase1).max() < np.flatnonzero(phase2).min()


def test_a_slow_loop_is_rerecorded(rig, tmp_path, capsys):
    rig.operate(leaders, base)
    assert teleop_cli(rig, tmp_path, "--episodes", 1, "--episode-len", 10, "--min-hz", 1000, "--max-tries", 2) == 1
    err = capsys.readouterr().err
    assert err.count("below 1000 Hz: re-record this episode? [Y/n] y (no terminal)") == 2
    assert "only 0 of 1 episodes" in err and episode_files(tmp_path) == []


# -----------------------------------------------------------------------------
# faults mid-episode


def follower_goals(rig) -> list[int]:
    return [rig.arms[a].get(i, dynamixel.GOAL_POSITION, 4) for a in ("follower_left", "follower_right")
            for i in robot.JOINT_IDS]


FAULTS = {
    "servo silent": (lambda rig: rig.arms["follower_right"].silence(4),
                     r"follower_right arm: servo 4 on /dev/\S+: no answer within"),
    "corrupted replies": (lambda rig: rig.arms["leader_left"].corrupt_next(7, times=5),
                          r"leader_left arm: servo 7 on /dev/\S+: corrupted reply after 3 attempts"),
    "E-stop": (lambda rig: rig.tracer.estop(), r"Tracer on rig-\d+: vehicle state E-stop"),
    "Tracer error code": (lambda rig: rig.tracer.set_error(0x0100),
                          r"Tracer on rig-\d+: error 0x0100 \(motor driver\)"),
    "CAN silence": (lambda rig: rig.tracer.silence(), r"Tracer on rig-\d+: no feedback for \d+\.\d\d s"),
    # unplugged: a USB adapter (the port fails), a cable inside a daisy chain (servo 4 and after go silent),
    # the USB-CAN adapter (the interface fails; then no zero command can reach the base: its own timeout stops it)
    "USB adapter unplugged": (lambda rig: rig.arms["follower_left"].unplug(),
                              r"follower_left arm: serial port /dev/\S+ failed \(.*\): its USB adapter unplugged"),
    "servo cable unplugged": (lambda rig: rig.arms["leader_right"].unplug(4),
                              r"leader_right arm: servo 4 on /dev/\S+: no answer within"),
    "CAN adapter unplugged": (lambda rig: rig.tracer.unplug(),
                              r"Tracer on rig-\d+: the CAN interface failed \(.*No such device.*\): its adapter"),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_a_fault_stops_the_base_holds_the_followers_and_keeps_a_valid_partial_episode(rig, tmp_path, capsys,
                                                                                      fault):
    inject, message = FAULTS[fault]
    rig.operate(leaders, base, faults=[(0.6, lambda: inject(rig))])  # at the 30th step (the rig's time is steps)
    assert teleop_cli(rig, tmp_path, "--episodes", 2, "--episode-len", 200) == 1
    err = capsys.readouterr().err
    assert "fault: " in err and re.search(message, err), err
    if fault == "CAN silence":  # noticed once the silence has lasted FEEDBACK_TIMEOUT (later on a busy machine)
        assert float(re.search(r"no feedback for (\d+\.\d+) s", err)[1]) >= robot.FEEDBACK_TIMEOUT
    if fault == "CAN adapter unplugged":
        assert "no command reaches the base: its own 0.5 s timeout stops it, followers holding" in err
        assert not rig.tracer.commands  # nothing gets through
    else:
        assert "base sent a zero command, followers holding" in err
        assert rig.tracer.commands and rig.tracer.commands[-1] == (0.0, 0.0)
    goals = follower_goals(rig)
    assert all(rig.arms["follower_left"].get(i, dynamixel.TORQUE_ENABLE, 1) == 1 for i in robot.JOINT_IDS)
    time.sleep(0.1)
    assert follower_goals(rig) == goals  # nothing moves the followers after the fault
    [path] = episode_files(tmp_path)
    assert check_episode(path) == []
    with Episode(path) as ep:
        assert ep.attrs["partial"] and "fault" in ep.attrs and 10 < len(ep) < 200
    # no temporary file left
    assert sorted(os.listdir(tmp_path / "out")) == ["config.json", "episode_0.hdf5", "sessions.jsonl"]


def test_one_corrupted_reply_is_retried_and_the_episode_completes(rig, tmp_path):
    rig.operate(leaders, base, faults=[(0.3, lambda: rig.arms["follower_left"].corrupt_next(2))])
    assert teleop_cli(rig, tmp_path, "--episodes", 1, "--episode-len", 40) == 0
    [path] = episode_files(tmp_path)
    with Episode(path) as ep:
        assert len(ep) == 40 and "partial" not in ep.attrs
    assert rig.arms["follower_left"].corrupted == 1  # the corrupt reply was really sent, and survived


def test_a_camera_that_stops_ends_the_episode_and_discard_leaves_nothing(tmp_path, capsys):
    cameras = []  # a video runs out at the 50th step (a video of the right length would end at a wall-clock time,
    # which a loaded machine may put before the episode: its opening ceremony takes longer)
    with EmulatedRig(tmp_path) as rig, cameras_opened(cameras):
        rig.operate(leaders, base, faults=[(1.0, lambda: next(c for c in cameras if c.name == "cam_left_wrist").end())])
        assert teleop_cli(rig, tmp_path, "--episodes", 1, "--episode-len", 400, "--on-fault", "discard") == 1
    err = capsys.readouterr().err
    assert "camera cam_left_wrist" in err and "the video file ended" in err and "the episode was dropped" in err
    out = tmp_path / "out"  # a session that keeps nothing leaves no folder it made
    assert not out.exists() or not any(p.suffix == ".hdf5" or p.name.startswith(".") for p in out.iterdir())


# -----------------------------------------------------------------------------
# replay, park, leaders in sim


def test_replay_sends_the_episode_to_the_followers_and_the_base(rig, tmp_path, capsys):
    rig.operate(leaders, base)
    assert teleop_cli(rig, tmp_path, "--episodes", 1, "--episode-len", 50) == 0
    [path] = episode_files(tmp_path)
    with Episode(path) as ep:
        action, base_action = ep.action, ep.base_action
    config = tmp_path / "robot.json"
    assert teleop.main(["--replay", str(path), "--config", str(config)]) == 0
    assert "replayed 50 steps" in capsys.readouterr().out
    assert rig.tracer.can_mode
    sent = np.array([c for c in rig.tracer.commands if c != (0.0, 0.0)])
    np.testing.assert_allclose(sent, base_action[np.any(base_action != 0, axis=1)], atol=1e-3)
    last = [dynamixel.ticks_to_rad(dynamixel.to_signed(rig.arms["follower_left"].get(i, dynamixel.GOAL_POSITION, 4), 4))
            for i in robot.JOINT_IDS[:6]]
    np.testing.assert_allclose(last, action[-1, :6], atol=2e-3)
    assert rig.tracer.commands[-1] == (0.0, 0.0)  # stopped on close


def test_sleep_parks_every_arm_and_turns_torque_off(rig, tmp_path, capsys):
    config = rig.write_config(tmp_path / "robot.json")
    assert teleop.main(["--sleep", "--config", str(config)]) == 0
    for name, spec in (("follower_left", robot.VX300S), ("leader_right", robot.WX250S)):
        chain = rig.arms[name]
        pose = [dynamixel.ticks_to_rad(chain.get(i, dynamixel.PRESENT_POSITION, 4)) for i in robot.JOINT_IDS[:6]]
        np.testing.assert_allclose(pose, spec.sleep_pose, atol=2e-3)
        assert all(chain.get(i, dynamixel.TORQUE_ENABLE, 1) == 0 for i in robot.JOINT_IDS)


def test_real_leaders_drive_the_sim_and_the_keyboard_drives_the_base(rig, tmp_path, monkeypatch):
    read, write = os.pipe()
    os.write(write, b"www a")  # three steps forward, a stop, then one step of left turn
    keys = teleop.BaseKeys
    monkeypatch.setattr(teleop, "BaseKeys", lambda fd: keys(read))  # keys from the pipe, as from a terminal
    rig.operate(leaders, base)
    config = rig.write_config(tmp_path / "robot.json")
    out = tmp_path / "out"
    rc = teleop.main(["--sim", "--leaders", "--task", "mobile_handover", "--episodes", "1", "--keep-failed",
                      "--max-tries", "1", "--episode-len", "40", "--image-size", "24", "32", "--out", str(out),
                      "--config", str(config), "--base-label", "command",  # the keys' commands, to compare
                      "--min-hz", "0"])  # however slow a loaded machine runs the loop, the episode is kept
    assert rc == 1  # 40 steps of sines do not hand a cube over: kept as failed, and the session falls short
    os.close(write)
    [path] = find_episodes(out)
    with Episode(path) as ep:
        assert ep.sim is True and ep.attrs["operator"] == "leaders" and not ep.attrs["success"]
        action, qpos, base_action = ep.action, ep.qpos, ep.base_action
    np.testing.assert_allclose(base_action, np.tile([0.0, keys.STEP_W], (40, 1)))
    assert action[:, 0].std() > 0.05
    assert np.corrcoef(qpos[5:, 0], action[4:-1, 0])[0, 1] > 0.9  # the sim arm follows the leader
    os.close(read)


def test_a_leader_fault_in_sim_stiffens_the_leaders(rig, tmp_path, monkeypatch, capsys):
    keys = teleop.BaseKeys
    monkeypatch.setattr(teleop, "BaseKeys", lambda fd: keys(None))  # no keyboard: the base stays still
    rig.operate(leaders, base, faults=[(0.3, lambda: rig.arms["leader_left"].silence(4))])
    config = rig.write_config(tmp_path / "robot.json")
    assert teleop.main(["--sim", "--leaders", "--task", "transfer_cube", "--episodes", "1", "--episode-len", "100",
                        "--image-size", "24", "32", "--out", str(tmp_path / "out"), "--config", str(config),
                        "--min-hz", "0"]) == 1
    assert "leader_left arm: servo 4" in capsys.readouterr().err
    right = rig.arms["leader_right"]
    assert all(right.get(i, dynamixel.TORQUE_ENABLE, 1) == 1 for i in robot.JOINT_IDS)  # held, not fallen
