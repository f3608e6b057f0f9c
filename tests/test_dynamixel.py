"""dynamixel.py: packet framing against the e-manual's vectors, and DynamixelBus against emulated servos."""

import time

import pytest

import dynamixel
from dynamixel import DynamixelBus, DynamixelError, HardwareError
from tests.emulators import XM430_W350, EmulatedServoChain

IDS = [1, 2, 4, 6, 7, 8, 9]  # the master servos of one arm


@pytest.fixture
def chain():
    with EmulatedServoChain(IDS) as c:
        yield c


@pytest.fixture
def bus(chain):
    with DynamixelBus(chain.port, timeout=0.05) as b:
        yield b


# ---- framing (spec/hardware.md section 4)

SPEC_PACKETS = [
    (1, dynamixel.PING, b"", "FF FF FD 00 01 03 00 01 19 4E"),
    (1, dynamixel.READ, bytes([0x84, 0, 4, 0]), "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    (0xFE, dynamixel.SYNC_READ, bytes([0x84, 0, 4, 0, 1, 2]), "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"),
    (1, dynamixel.REBOOT, b"", "FF FF FD 00 01 03 00 08 2F 4E"),
    # the e-manual's Write (512 to Goal_Position, ID 1) and Sync Write (150 to ID 1, 170 to ID 2) examples
    (1, dynamixel.WRITE, bytes([0x74, 0, 0, 2, 0, 0]), "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    (0xFE, dynamixel.SYNC_WRITE, bytes([0x74, 0, 4, 0, 1, 0x96, 0, 0, 0, 2, 0xAA, 0, 0, 0]),
     "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87"),
]


@pytest.mark.parametrize("dxl_id, inst, params, expected", SPEC_PACKETS)
def test_packets_match_spec(dxl_id, inst, params, expected):
    expected = bytes.fromhex(expected)
    assert dynamixel.make_packet(dxl_id, inst, params) == expected
    assert dynamixel.crc16(expected[:-2]) == int.from_bytes(expected[-2:], "little")


def test_the_manuals_read_reply_parses():
    # the e-manual's status packet for a Read of Present_Position from ID 1: no error, 166
    reply = bytes.fromhex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")
    assert dynamixel.parse_status(reply) == (1, 0, bytes([0xA6, 0, 0, 0]))


def test_the_bus_sends_the_manuals_bytes(bus, chain):
    """What DynamixelBus puts on the wire for a Write and a Sync Write, byte for byte (the emulator records the
    packets it receives), against the e-manual's examples rather than the driver's own builder."""
    raw = []
    write = bus.ser.write

    def spy(data):
        raw.append(bytes(data))
        return write(data)

    bus.ser.write = spy
    bus.write(1, dynamixel.GOAL_POSITION, 512, 4)
    bus.sync_write(dynamixel.GOAL_POSITION, 4, {1: 150, 2: 170})
    assert bytes.fromhex("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89") in raw
    assert bytes.fromhex("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87") in raw


def test_crc_is_buypass():
    assert dynamixel.crc16(b"123456789") == 0xFEE8  # the CRC-16/BUYPASS check value


def test_stuffing_round_trip():
    for raw in [b"", b"\xff\xff\xfd", b"\xff\xff\xfd\xfd", b"\x01\xff\xff\xfd\xff\xff\xfd\x02", b"\xff\xff\xff\xfd"]:
        assert dynamixel.unstuff(dynamixel.stuff(raw)) == raw
    assert dynamixel.stuff(b"\x01\xff\xff\xfd\x02") == b"\x01\xff\xff\xfd\xfd\x02"
    # a stuffed packet: LEN counts the extra byte, the CRC covers the stuffed bytes, the parser undoes it
    packet = dynamixel.make_packet(3, dynamixel.STATUS, b"\x00\xff\xff\xfd\x07")
    assert packet[5] == 3 + 5 + 1
    assert dynamixel.parse_status(packet) == (3, 0, b"\xff\xff\xfd\x07")


def test_parse_status_rejects_corruption():
    good = dynamixel.make_packet(1, dynamixel.STATUS, b"\x00\x10")
    for bad in [good[:-1] + bytes([good[-1] ^ 1]), b"\xff\xff\xfe" + good[3:], good[:-3] + good[-2:]]:
        with pytest.raises(ValueError):
            dynamixel.parse_status(bad)


def test_signed_and_error_types():
    assert dynamixel.to_signed(0xFFFFFFFF, 4) == -1
    assert dynamixel.to_signed(0x7FFF, 2) == 0x7FFF
    assert dynamixel.to_signed(0x8000, 2) == -32768
    assert issubclass(DynamixelError, HardwareError) and issubclass(HardwareError, RuntimeError)


# ---- the bus against emulated servos


def test_ping_read_write(bus, chain):
    assert bus.ping(1) == XM430_W350
    assert bus.read(4, dynamixel.PRESENT_POSITION, 4) == 2048
    bus.write(4, dynamixel.TORQUE_ENABLE, 1, 1)
    bus.write(4, dynamixel.GOAL_POSITION, 3000, 4)
    assert chain.get(4, dynamixel.GOAL_POSITION, 4) == 3000
    assert bus.read(4, dynamixel.PRESENT_POSITION, 4) == 3000
    bus.write(4, dynamixel.GOAL_VELOCITY, -5, 4)
    assert dynamixel.to_signed(bus.read(4, dynamixel.GOAL_VELOCITY, 4), 4) == -5


def test_stale_input_is_flushed(bus, chain):
    stale = dynamixel.make_packet(1, dynamixel.STATUS, b"\x00\x99\x99\x99\x99") + b"\x00garbage"
    chain.inject(stale)
    deadline = time.monotonic() + 60  # the kernel passes pty bytes on in its own time: wait until they are there
    while bus.ser.in_waiting < len(stale) and time.monotonic() < deadline:
        time.sleep(0.001)
    assert bus.read(1, dynamixel.PRESENT_POSITION, 4) == 2048


def test_sync_read_is_one_packet(bus, chain):
    for i in IDS:
        chain.set(i, dynamixel.PRESENT_POSITION, 1000 + i, 4)
    before = len(chain.packets)
    assert bus.sync_read(dynamixel.PRESENT_POSITION, 4, IDS) == {i: 1000 + i for i in IDS}
    assert len(chain.packets) - before == 1 and chain.packets[-1][:2] == (dynamixel.BROADCAST_ID, dynamixel.SYNC_READ)


def test_sync_write(bus, chain):
    bus.sync_write(dynamixel.GOAL_POSITION, 4, {i: 2000 + i for i in IDS})
    assert chain.wait_for(dynamixel.SYNC_WRITE) and chain.count(dynamixel.SYNC_WRITE) == 1
    assert bus.sync_read(dynamixel.GOAL_POSITION, 4, IDS) == {i: 2000 + i for i in IDS}


def test_reboot_clears_hardware_error(bus, chain):
    chain.set_hardware_error(9, 1 << 5)
    with pytest.raises(DynamixelError, match="servo 9 .*hardware error alert.*overload"):
        bus.read(9, dynamixel.PRESENT_POSITION, 4)
    assert bus.hardware_error_status(9) == 1 << 5
    bus.reboot(9)  # the reply comes before the reboot, alert still set; then the servo is silent while it boots
    assert chain.reboots[9] == 1
    bus.write(9, dynamixel.TORQUE_ENABLE, 1, 1)  # the first write after the reboot is answered: the driver waited
    assert chain.get(9, dynamixel.TORQUE_ENABLE, 1) == 1 and bus.hardware_error_status(9) == 0
    assert bus.read(9, dynamixel.PRESENT_POSITION, 4) == 2048


def test_a_servo_that_does_not_boot_again_is_named():
    with EmulatedServoChain(IDS, boot_time=10.0) as chain, DynamixelBus(chain.port, timeout=0.05) as bus:
        with pytest.raises(DynamixelError, match=f"servo 9 on {chain.port}: no answer within 0.2 s of its reboot"):
            bus.reboot(9, boot_timeout=0.2)


def test_status_error_names_id_and_meaning(bus, chain):
    chain.fail_next(6, 4)
    with pytest.raises(DynamixelError, match="servo 6 on .*data range error") as e:
        bus.write(6, dynamixel.GOAL_POSITION, 5000, 4)
    assert (e.value.servo_id, e.value.code, e.value.port) == (6, 4, chain.port)
    chain.fail_next(7, 7)
    with pytest.raises(DynamixelError, match="servo 7 .*access error"):
        bus.sync_read(dynamixel.PRESENT_POSITION, 4, IDS)


def test_an_eeprom_write_with_torque_on_is_refused(bus, chain):
    """As on the servo: EEPROM (below Torque_Enable) takes writes only with torque off; the driver says which."""
    bus.write(6, dynamixel.TORQUE_ENABLE, 1, 1)
    with pytest.raises(DynamixelError, match="servo 6 on .*access error"):
        bus.write(6, dynamixel.OPERATING_MODE, dynamixel.CURRENT_BASED_POSITION_MODE, 1)
    assert chain.get(6, dynamixel.OPERATING_MODE, 1) == dynamixel.POSITION_MODE  # not written
    bus.write(6, dynamixel.TORQUE_ENABLE, 0, 1)
    bus.write(6, dynamixel.OPERATING_MODE, dynamixel.CURRENT_BASED_POSITION_MODE, 1)
    assert chain.get(6, dynamixel.OPERATING_MODE, 1) == dynamixel.CURRENT_BASED_POSITION_MODE


def test_silent_servo_times_out(bus, chain):
    chain.silence(7)
    with pytest.raises(DynamixelError, match=f"servo 7 on {chain.port}: no answer within 50 ms"):
        bus.ping(7)
    assert chain.count(dynamixel.PING) == 1  # silence is not asked again (only a corrupt reply is)
    with pytest.raises(DynamixelError, match="servo 7 on"):
        bus.sync_read(dynamixel.PRESENT_POSITION, 4, IDS)
    assert chain.count(dynamixel.SYNC_READ) == 1
    chain.silence(7, False)
    assert bus.ping(7) == XM430_W350


def test_a_reply_that_came_in_time_is_read_however_late_the_driver_looks(chain, monkeypatch):
    """The deadline is on the servo, not on this process: a reply already in the port's buffer when the driver's
    thread next runs, past its deadline (a loaded machine kept it from the CPU), is taken, not called silence."""
    calls, bus = [], None

    def late() -> float:  # the bus's clock: the deadline is set, then the thread wakes past it, the reply waiting
        calls.append(time.monotonic())
        if len(calls) == 1:
            return 0.0
        while bus.ser.in_waiting < 14 and time.monotonic() < calls[0] + 60:  # a ping's reply: 14 bytes
            time.sleep(0.001)
        return 1.0  # 20 times the timeout

    with monkeypatch.context() as m:  # a bus takes its port's clock when it opens
        m.setitem(dynamixel.PORT_CLOCKS, chain.port, lambda bus: late)
        bus = DynamixelBus(chain.port, timeout=0.05)
    with bus:
        assert bus.ping(1) == XM430_W350
        assert len(calls) == 2 and chain.count(dynamixel.PING) == 1


def test_an_emulator_kept_from_the_cpu_is_not_a_silent_servo(bus, chain):
    """The emulated servos answer from a thread of this process, which a loaded machine may not run for longer
    than the driver's timeout; the driver's deadlines count on the chain's clock (dynamixel.PORT_CLOCKS), which
    stands still until the emulator has served the packet, so its servos answer in time as real ones would."""
    import threading
    holding, release = threading.Event(), threading.Event()

    def stall():  # the emulator cannot carry out an instruction while its lock is held
        with chain._lock:
            holding.set()
            release.wait(60)

    stalls = threading.Thread(target=stall)
    stalls.start()
    assert holding.wait(60)
    threading.Timer(0.5, release.set).start()  # ten times the driver's timeout
    try:
        assert bus.ping(1) == XM430_W350
    finally:
        release.set()
        stalls.join()
    chain.silence(7)  # and a silent servo is still silent
    with pytest.raises(DynamixelError, match="servo 7 on .*no answer within 50 ms"):
        bus.ping(7)


def test_corrupt_reply_is_retried(bus, chain):
    chain.corrupt_next(2, times=2)
    assert bus.read(2, dynamixel.PRESENT_POSITION, 4) == 2048
    assert chain.count(dynamixel.READ) == 3
    chain.corrupt_next(4)  # one servo of a sync read: the whole sync read is asked again
    assert bus.sync_read(dynamixel.PRESENT_POSITION, 4, IDS) == {i: 2048 for i in IDS}
    assert chain.count(dynamixel.SYNC_READ) == 2
    chain.corrupt_next(2, times=3)
    with pytest.raises(DynamixelError, match="servo 2 on .*corrupted reply after 3 attempts"):
        bus.read(2, dynamixel.PRESENT_POSITION, 4)
