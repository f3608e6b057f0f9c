"""The Tracer base driver: frame encodings byte for byte, then against EmulatedTracer on a virtual CAN bus."""

import itertools
import time

import can
import pytest

import robot
from tests.emulators import EmulatedTracer

_channels = itertools.count()


def wait_for(predicate, timeout: float = 30.0) -> bool:
    """Whether `predicate` comes true; the timeout only catches a hang (threads run late on a loaded machine)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def rig():
    channel = f"tracer-test-{next(_channels)}"
    emulator = EmulatedTracer(channel)
    base = robot.TracerBase(channel, bus=can.Bus(interface="virtual", channel=channel))
    yield emulator, base
    base.close()
    emulator.close()


def test_encode_motion():
    assert robot.encode_motion(0.5, -0.25) == bytes([0x01, 0xF4, 0xFF, 0x06, 0, 0, 0, 0])
    assert robot.encode_motion(0.0, 0.0) == bytes(8)


def test_parse_frames():
    s = robot.parse_system_state(bytes([0x01, 0x01, 0x00, 0xFA, 0x01, 0x01, 0x00, 0x07]))
    assert (s.vehicle_state, s.control_mode, s.battery, s.error_code) == (1, 1, 25.0, 0x0101)
    assert robot.describe_tracer_error(0x0101) == "battery under-voltage fault, motor driver"
    assert robot.parse_motion_state(bytes([0xFE, 0x0C, 0x00, 0x64, 0, 0, 0, 0])) == (-0.5, 0.1)
    assert robot.parse_odometry(bytes([0xFF, 0xFF, 0xFF, 0x9C, 0x00, 0x00, 0x04, 0xD2])) == (-0.1, 1.234)


def test_command_clamps_and_enable_selects_can_mode(rig):
    emulator, base = rig
    base.enable()
    assert wait_for(lambda: emulator.can_mode)
    base.command(3.0, -5.0)
    assert wait_for(lambda: (1.5, -1.0) in emulator.commands)  # (the watchdog's zeros follow 0.1 s later)
    with pytest.raises(ValueError, match="non-finite"):
        base.command(float("nan"), 0.0)


def test_enable_refuses_a_base_the_remote_control_drives(rig):
    emulator, base = rig
    emulator.remote(True)
    with pytest.raises(robot.TracerError, match=f"{emulator.channel}.*control mode is RC \\(3\\).*remote control"):
        base.enable(timeout=1.0)  # the base reports its mode every 20 ms: 1 s without a report is a broken link
    base.command(0.5, 0.0)  # what a run that started anyway would send: the base ignores it
    time.sleep(0.1)
    assert emulator.velocity == (0.0, 0.0) and emulator.x == 0.0


def test_check_stops_a_run_when_the_remote_control_takes_over(rig):
    emulator, base = rig
    base.enable()
    base.check()
    emulator.remote(True)
    assert wait_for(lambda: base.state.control_mode == 3)
    with pytest.raises(robot.TracerError, match="control mode is RC"):
        base.check()


def test_a_base_only_listened_to_may_be_in_any_mode(rig):
    """Teleoperation backdrives the base and never enables it: standby or RC is no fault there."""
    emulator, base = rig
    emulator.remote(True)
    assert wait_for(lambda: base.state.control_mode == 3)
    base.check()


def test_velocity_and_odometry_follow_commands(rig):
    emulator, base = rig
    base.enable()
    assert wait_for(lambda: emulator.can_mode)
    end = time.monotonic() + 0.3
    while time.monotonic() < end or not emulator.commands:
        base.command(0.5, 0.2)
        time.sleep(0.02)
    assert wait_for(lambda: base.velocity() == (pytest.approx(0.5), pytest.approx(0.2)))
    base.command(0.0, 0.0)
    assert wait_for(lambda: emulator.velocity == (0.0, 0.0))
    # how far it went depends on how long the commands drove it, which a loaded machine stretches; the odometry
    # the driver reads must be the emulated wheels' travel, and the wheels must have turned as v and w say
    assert wait_for(lambda: base.odometry() == (pytest.approx(emulator.left, abs=1e-3),
                                                pytest.approx(emulator.right, abs=1e-3)))
    left, right = base.odometry()
    assert left > 0.05 and right / left == pytest.approx(0.55 / 0.45, rel=0.02)  # v -+ w * track / 2
    assert emulator.x == pytest.approx((left + right) / 2, rel=0.02)  # a gentle arc: x is about the travel
    base.check()
    assert base.state.control_mode == 1 and base.state.battery == 25.0


def test_watchdog_sends_zero_when_commands_stop(rig):
    emulator, base = rig
    base.enable()
    sent = time.monotonic()  # before the command: the watchdog counts from the command, which is later
    base.command(0.5, 0.0)

    def zero_after() -> int | None:  # the first zero the base received after the command
        commands = list(emulator.commands)
        after = commands.index((0.5, 0.0)) if (0.5, 0.0) in commands else len(commands)
        return next((i for i in range(after, len(commands)) if commands[i] == (0.0, 0.0)), None)

    assert wait_for(lambda: zero_after() is not None and zero_after() < len(emulator.command_times))
    assert emulator.command_times[zero_after()] - sent >= base.watchdog  # not sooner (later on a busy machine)
    assert wait_for(lambda: base.velocity() == (0.0, 0.0))


def test_close_sends_zero():
    channel = f"tracer-test-{next(_channels)}"
    with EmulatedTracer(channel) as emulator:
        base = robot.TracerBase(channel, watchdog=10.0, bus=can.Bus(interface="virtual", channel=channel))
        base.command(0.3, 0.1)
        assert wait_for(lambda: emulator.last_command == (0.3, 0.1))
        base.close()
        assert wait_for(lambda: emulator.last_command == (0.0, 0.0))


def test_estop_and_error_code_make_check_raise(rig):
    emulator, base = rig
    assert wait_for(lambda: base.state.stamp > 0 and base.stamps[robot.ODOMETRY] > 0)
    base.check()
    emulator.estop(True)
    assert wait_for(lambda: base.state.vehicle_state == 1)
    with pytest.raises(robot.TracerError, match=f"{emulator.channel}.*E-stop"):
        base.check()
    emulator.estop(False)
    emulator.set_error(0x0100)
    assert wait_for(lambda: base.state.vehicle_state == 0 and base.state.error_code == 0x0100)
    with pytest.raises(robot.TracerError, match=f"{emulator.channel}.*motor driver"):
        base.check()
    base.clear_faults()
    assert wait_for(lambda: base.state.error_code == 0)
    base.check()


def test_no_feedback_makes_check_raise():
    channel = f"tracer-test-{next(_channels)}"
    with robot.TracerBase(channel, bus=can.Bus(interface="virtual", channel=channel)) as base:
        time.sleep(robot.FEEDBACK_TIMEOUT + 0.05)
        with pytest.raises(robot.TracerError, match=f"{channel}.*no feedback") as e:
            base.check()
        assert e.value.channel == channel
