"""The arms (robot.Arm) against an emulated servo chain with the arm's IDs, shadows included."""

import math
import time

import numpy as np
import pytest

import dynamixel
import robot
from tests.emulators import EmulatedServoChain

ALL_IDS = (*robot.JOINT_IDS, *robot.SHADOW_IDS)


@pytest.fixture
def chain():
    with EmulatedServoChain(ALL_IDS) as c:
        yield c


def make_arm(chain, spec=robot.VX300S, **kw):
    bus = dynamixel.DynamixelBus(chain.port)
    return bus, robot.Arm(bus, spec, "puppet_left", **kw)


def goals(chain) -> list[int]:
    return [dynamixel.to_signed(chain.get(i, dynamixel.GOAL_POSITION, 4), 4) for i in robot.JOINT_IDS]


def writes(chain, address: int) -> list[tuple[int, int]]:
    """(packet index, servo id) of every single-servo write to `address`."""
    return [(k, i) for k, (i, inst, p) in enumerate(chain.packets)
            if inst == dynamixel.WRITE and int.from_bytes(p[:2], "little") == address]


def test_ticks_rad_round_trip():
    assert dynamixel.rad_to_ticks(0.0) == 2048 and dynamixel.rad_to_ticks(math.pi) == 4096
    assert dynamixel.rad_to_ticks(-math.pi) == 0
    for rad in np.linspace(-3.1, 3.1, 41):
        assert abs(dynamixel.ticks_to_rad(dynamixel.rad_to_ticks(rad)) - rad) <= math.pi / 4096 + 1e-12
    for ticks in (0, 1, 841, 2048, 3504, 4095):
        assert dynamixel.rad_to_ticks(dynamixel.ticks_to_rad(ticks)) == ticks


def test_gripper_normalization_at_constants():
    leader, follower = robot.WX250S, robot.VX300S
    assert robot.gripper_to_normalized(leader, robot.MASTER_GRIPPER_JOINT_OPEN) == pytest.approx(1)
    assert robot.gripper_to_normalized(leader, robot.MASTER_GRIPPER_JOINT_CLOSE) == pytest.approx(0)
    # the follower reads through its finger position, whose constants the linkage reproduces to 0.1 mm
    assert robot.finger_position(follower, robot.PUPPET_GRIPPER_JOINT_OPEN) == pytest.approx(0.05789, abs=1e-4)
    assert robot.finger_position(follower, robot.PUPPET_GRIPPER_JOINT_CLOSE) == pytest.approx(0.01843, abs=1e-4)
    assert robot.gripper_to_normalized(follower, robot.PUPPET_GRIPPER_JOINT_OPEN) == pytest.approx(1, abs=0.005)
    assert robot.gripper_to_normalized(follower, robot.PUPPET_GRIPPER_JOINT_CLOSE) == pytest.approx(0, abs=0.005)
    for spec in (leader, follower):
        assert robot.normalized_to_gripper(spec, 1) == pytest.approx(spec.gripper_joint[0])
        assert robot.normalized_to_gripper(spec, 0) == pytest.approx(spec.gripper_joint[1])


def test_read_is_one_sync_read_and_returns_rad(chain):
    q = [0.3, -0.9, 1.1, -0.2, 0.5, 1.5, robot.MASTER_GRIPPER_JOINT_OPEN]
    for i, rad in zip(robot.JOINT_IDS, q, strict=True):
        chain.set(i, dynamixel.PRESENT_POSITION, dynamixel.rad_to_ticks(rad), 4)
    chain.set(2, dynamixel.PRESENT_VELOCITY, -10, 4)
    chain.set(4, dynamixel.PRESENT_CURRENT, -100, 2)
    bus, arm = make_arm(chain, robot.WX250S)
    with bus:
        qpos, qvel, effort = arm.read()
        assert chain.count(dynamixel.SYNC_READ) == 1 and len(chain.packets) == 1
        arm.read()
        assert chain.count(dynamixel.SYNC_READ) == 2 and len(chain.packets) == 2
    assert qpos.shape == qvel.shape == effort.shape == (7,)
    np.testing.assert_allclose(qpos[:6], q[:6], atol=math.pi / 2048)
    assert qpos[6] == pytest.approx(1, abs=0.01)  # leader gripper normalized from its angle
    assert qvel[1] == pytest.approx(-10 * 0.229 * 2 * math.pi / 60) and effort[2] == pytest.approx(-269)
    assert not qvel[[0, 2, 3, 4, 5, 6]].any() and not effort[[0, 1, 3, 4, 5, 6]].any()


def test_command_one_sync_write_clamped_to_limits(chain):
    bus, arm = make_arm(chain, max_step=10.0)
    with bus:
        arm.command([4.0, 5.0, -5.0, 0.1, 9.0, -9.0, 2.0])
        assert chain.wait_for(dynamixel.SYNC_WRITE, 1)
        assert chain.count(dynamixel.SYNC_READ) == 1  # the first command starts from where the arm is
        lo, hi = zip(*robot.VX300S.joint_limits, strict=True)
        expected = [hi[0], hi[1], lo[2], 0.1, hi[4], lo[5], robot.PUPPET_GRIPPER_JOINT_OPEN]
        assert goals(chain) == [dynamixel.rad_to_ticks(r) for r in expected]
        arm.command([0, 0, 0, 0, 0, 0, 0.0])
        assert chain.wait_for(dynamixel.SYNC_WRITE, 2) and chain.count(dynamixel.SYNC_WRITE) == 2
        assert chain.count(dynamixel.SYNC_READ) == 1
        assert goals(chain)[6] == dynamixel.rad_to_ticks(robot.PUPPET_GRIPPER_JOINT_CLOSE)


def test_follower_gripper_command_in_ticks(chain):
    bus, arm = make_arm(chain, max_step=10.0)
    with bus:
        for k, g in enumerate((1.0, 0.0, 0.5), start=1):
            arm.command([0, 0, 0, 0, 0, 0, g])
            assert chain.wait_for(dynamixel.SYNC_WRITE, k)
            open_, close = robot.PUPPET_GRIPPER_JOINT_OPEN, robot.PUPPET_GRIPPER_JOINT_CLOSE
            angle = g * (open_ - close) + close
            assert goals(chain)[6] == round(angle * 2048 / math.pi + 2048)
    assert goals(chain)[6] == 2048 + round((1.4910 - 0.6213) / 2 * 2048 / math.pi)


def test_command_bounds_the_step(chain):
    bus, arm = make_arm(chain, max_step=0.1)
    with bus:
        for k in range(1, 4):
            arm.command([1.0, -0.5, 0, 0, 0, 0, 0.5])
            assert chain.wait_for(dynamixel.SYNC_WRITE, k)
            g = goals(chain)
            assert g[0] == dynamixel.rad_to_ticks(0.1 * k) and g[1] == dynamixel.rad_to_ticks(-0.1 * k)
        assert arm.last_command[6] == pytest.approx(0.5)  # from the emulated gripper at 0 rad: within 0.1 of it


def test_follower_gripper_units_are_one_throughout(chain):
    """The follower's qpos gripper goes through the finger position, commands through the servo angle (ALOHA's
    units). qvel must be the rate of change of qpos, and a first command must start from where the gripper is
    in command units: a command to stay put sends the present angle back, however tight the step bound."""
    gripper, theta, h = robot.JOINT_IDS[-1], 1.19, 0.05  # near open, where the two normalizations differ most
    open_, close = robot.PUPPET_GRIPPER_JOINT_OPEN, robot.PUPPET_GRIPPER_JOINT_CLOSE
    bus, arm = make_arm(chain, max_step=0.01)
    with bus:
        g = []
        for a in (theta - h, theta + h):
            chain.set(gripper, dynamixel.PRESENT_POSITION, dynamixel.rad_to_ticks(a), 4)
            g.append(arm.read()[0][6])
        chain.set(gripper, dynamixel.PRESENT_POSITION, dynamixel.rad_to_ticks(theta), 4)
        chain.set(gripper, dynamixel.PRESENT_VELOCITY, 20, 4)
        rate = 20 * dynamixel.RAD_PER_S_PER_UNIT  # rad/s
        assert arm.read()[1][6] == pytest.approx((g[1] - g[0]) / (2 * h) * rate, rel=0.02)
        present = dynamixel.ticks_to_rad(dynamixel.rad_to_ticks(theta))
        arm.command([0, 0, 0, 0, 0, 0, (present - close) / (open_ - close)])
        assert chain.wait_for(dynamixel.SYNC_WRITE, 1)
        assert abs(goals(chain)[6] - dynamixel.rad_to_ticks(theta)) <= 1


def test_a_gripper_closing_on_an_object_holds_it_at_its_current_limit_where_a_joint_would_overload(chain):
    """Why the follower gripper runs in current-based position mode: closed on an object, it stops there and
    presses with its Current_Limit (300 units, 807 mA); a servo in position mode pushing on an obstacle trips
    its overload error, and the driver names the servo and the cause."""
    gripper = robot.JOINT_IDS[-1]
    bus, arm = make_arm(chain, max_step=10.0)
    with bus:
        arm.set_modes()
        chain.set(gripper, dynamixel.PRESENT_POSITION, dynamixel.rad_to_ticks(robot.PUPPET_GRIPPER_JOINT_OPEN), 4)
        arm.hold()
        obstacle = dynamixel.rad_to_ticks(0.2)  # something between the fingers
        chain.obstruct(gripper, obstacle)
        arm.command([0, 0, 0, 0, 0, 0, 0.0])  # close
        qpos, _, effort = arm.read()
        assert qpos[6] == pytest.approx(robot.gripper_to_normalized(robot.VX300S, dynamixel.ticks_to_rad(obstacle)))
        assert effort[6] == pytest.approx(-300 * dynamixel.MA_PER_UNIT)  # pressing towards closed
        assert chain.get(gripper, dynamixel.TORQUE_ENABLE, 1) == 1
        arm.command([0, 0, 0, 0, 0, 0, 1.0])  # opening lets go of it
        assert arm.read()[0][6] == pytest.approx(1.0, abs=0.01) and arm.read()[2][6] == 0
        chain.obstruct(1, dynamixel.rad_to_ticks(0.1))  # the waist, in position mode, against something
        arm.command([0.5, 0, 0, 0, 0, 0, 0.0])
        with pytest.raises(dynamixel.DynamixelError, match="servo 1 .*overload"):
            arm.read()


def test_set_modes_with_torque_off_first(chain):
    for i in ALL_IDS:
        chain.set(i, dynamixel.TORQUE_ENABLE, 1, 1)
        chain.set(i, dynamixel.OPERATING_MODE, dynamixel.PWM_MODE, 1)
    bus, arm = make_arm(chain)
    with bus:
        arm.set_modes()
    for i in ALL_IDS:
        assert chain.get(i, dynamixel.TORQUE_ENABLE, 1) == 0
        assert chain.get(i, dynamixel.DRIVE_MODE, 1) == int(i in (2, 4, 7))
        assert chain.get(i, dynamixel.OPERATING_MODE, 1) == (dynamixel.CURRENT_BASED_POSITION_MODE if i == 9 else
                                                         dynamixel.POSITION_MODE)
    assert chain.get(9, dynamixel.CURRENT_LIMIT, 2) == 300
    torque_off = dict((i, k) for k, i in writes(chain, dynamixel.TORQUE_ENABLE))
    mode = writes(chain, dynamixel.OPERATING_MODE)
    assert sorted(i for _, i in mode) == sorted(ALL_IDS)
    assert all(torque_off[i] < k for k, i in mode)
    assert [i for _, i in writes(chain, dynamixel.CURRENT_LIMIT)] == [9]


def test_leader_modes_and_torque(chain):
    bus, arm = make_arm(chain, robot.WX250S)
    with bus:
        arm.set_modes()
        assert all(chain.get(i, dynamixel.OPERATING_MODE, 1) == dynamixel.POSITION_MODE for i in ALL_IDS)
        assert [chain.get(i, dynamixel.DRIVE_MODE, 1) for i in ALL_IDS] == [int(i in (3, 5, 7)) for i in ALL_IDS]
        assert not writes(chain, dynamixel.CURRENT_LIMIT)
        assert [chain.get(i, dynamixel.SECONDARY_ID, 1) for i in ALL_IDS] == [255] * 7 + [2, 4]
        assert all(chain.get(i, dynamixel.RETURN_DELAY_TIME, 1) == 0 for i in ALL_IDS)
        assert all(chain.get(i, dynamixel.VELOCITY_LIMIT, 4) == 131 for i in ALL_IDS)
        torque_on = bytes([dynamixel.TORQUE_ENABLE, 0, 1])
        on_before = [p for p in chain.packets if p[1] == dynamixel.WRITE and p[2][:3] == torque_on]
        arm.torque(True)
    # torque-on goes to the masters only; the shadows follow through their Secondary_ID
    on = [p for p in chain.packets if p[1] == dynamixel.WRITE and p[2][:2] == bytes([dynamixel.TORQUE_ENABLE, 0])
          and p[2][2] == 1][len(on_before):]
    assert sorted(p[0] for p in on) == sorted(robot.JOINT_IDS)
    assert [chain.get(i, dynamixel.TORQUE_ENABLE, 1) for i in ALL_IDS] == [1] * 9


def test_move_to_reaches_target_in_duration(chain):
    bus, arm = make_arm(chain)
    target = [0.5, -0.96, 1.16, 0.0, -0.3, 0.2, 1.0]
    with bus:
        arm.torque(True)
        t0 = time.monotonic()
        arm.move_to(target, duration=0.4, dt=0.02)
        elapsed = time.monotonic() - t0
        assert chain.wait_for(dynamixel.SYNC_WRITE, 20) and chain.count(dynamixel.SYNC_WRITE) == 20
        qpos, _, _ = arm.read()
    assert elapsed >= 0.38  # paced over the duration, not sent at once (how much longer is the machine's speed)
    np.testing.assert_allclose(qpos[:6], target[:6], atol=math.pi / 2048)
    assert qpos[6] == pytest.approx(1, abs=0.01)
    assert goals(chain) == [dynamixel.rad_to_ticks(a) for a in [*target[:6], robot.PUPPET_GRIPPER_JOINT_OPEN]]


def test_sleep_pose(chain):
    bus, arm = make_arm(chain, max_step=1.0)  # the default bound would need over 0.5 s for this fall
    with bus:
        arm.torque(True)
        arm.sleep_pose(duration=0.1)
        qpos, _, _ = arm.read()
    np.testing.assert_allclose(qpos[:6], robot.VX300S.sleep_pose, atol=math.pi / 2048)


def test_silent_servo_mid_read_names_id_and_port(chain):
    bus, arm = make_arm(chain)
    with bus:
        arm.read()
        chain.silence(4)
        with pytest.raises(dynamixel.DynamixelError) as e:
            arm.read()
    assert e.value.servo_id == 4 and e.value.port == chain.port
    assert "servo 4" in str(e.value) and chain.port in str(e.value)


@pytest.mark.parametrize("spec", [robot.VX300S, robot.WX250S])
@pytest.mark.parametrize("mount", [0, 37, -60])
def test_a_calibrated_shadow_reports_its_masters_position_and_follows_it_without_strain(spec, mount):
    """Master and shadow turn one joint from opposite sides, `mount` ticks out of line; the emulator applies
    Drive_Mode and Homing_Offset as the e-manual says, so this passes only if the calibration is right for
    the arm's directions (ViperX: reversed masters, WidowX: reversed shadows), not just the formula's sign."""
    def present(i: int) -> int:
        return dynamixel.to_signed(chain.get(i, dynamixel.PRESENT_POSITION, 4), 4)

    with EmulatedServoChain(ALL_IDS, coupled={3: (2, mount), 5: (4, -mount // 2)}) as chain:
        chain.set(2, dynamixel.PRESENT_POSITION, 2300, 4)  # wherever the arm was left at power-on
        chain.set(4, dynamixel.PRESENT_POSITION, 1700, 4)
        bus, arm = make_arm(chain, spec, max_step=10.0)
        with bus:
            arm.set_modes()
            assert (present(3), present(5)) == (present(2), present(4))
            arm.torque(True)
            for shoulder, elbow in ((-0.5, 0.9), (0.3, 1.4), (0.0, 0.0)):  # goals to both through Secondary_ID
                sent = chain.count(dynamixel.SYNC_WRITE)
                arm.command([0.0, shoulder, elbow, 0.0, 0.0, 0.0, 0.5])
                assert chain.wait_for(dynamixel.SYNC_WRITE, sent + 1)  # it gets no reply to wait for
                assert (present(2), present(4)) == (dynamixel.rad_to_ticks(shoulder), dynamixel.rad_to_ticks(elbow))
                assert (present(3), present(5)) == (present(2), present(4))
        assert chain.strain == {3: 0, 5: 0}  # neither shadow ever pulled against its master
