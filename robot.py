"""Real hardware for Mobile ALOHA, without ROS: the pieces that talk to the robot's devices.

The robot is four Dynamixel arms (two ViperX 300s followers, two WidowX 250s leaders), each on its own
U2D2 USB-serial adapter, an AgileX Tracer base on CAN, and three USB cameras. This first part is the
Dynamixel Protocol 2.0 bus: packet framing (CRC-16, byte stuffing), and `DynamixelBus`, which opens one
serial port and does ping, read, write, sync read, sync write and reboot, raising `DynamixelError` with
the servo ID, the port and the meaning of the error. The arms, the Tracer base, the cameras and
`MobileAloha` build on it. Facts (addresses, codes, packet layout) are from spec/hardware.md sections 1, 2, 4.

    with DynamixelBus("/dev/ttyDXL_puppet_left") as bus:
        bus.sync_write(GOAL_POSITION, 4, {1: 2048, 2: 2048})
        positions = bus.sync_read(PRESENT_POSITION, 4, [1, 2, 4, 6, 7, 8, 9])
"""

import math
import struct
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import can
import numpy as np
import serial

# ----------------------------------------------------------------------------------------------------------
# Dynamixel Protocol 2.0: constants

BROADCAST_ID = 0xFE
HEADER = b"\xff\xff\xfd\x00"  # FF FF FD, then a reserved 00

PING, READ, WRITE, REBOOT, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x08, 0x82, 0x83
STATUS = 0x55  # the instruction byte of every status (reply) packet

# X-series control table (XM430-W350; XM540-W270 uses the same addresses). Sizes in bytes are in the comments.
MODEL_NUMBER = 0  # 2
FIRMWARE_VERSION = 6  # 1
ID = 7  # 1
BAUD_RATE = 8  # 1, 3 = 1 Mbps
RETURN_DELAY_TIME = 9  # 1
DRIVE_MODE = 10  # 1, bit 0 reverse, bit 2 time-based profile
OPERATING_MODE = 11  # 1
SECONDARY_ID = 12  # 1
HOMING_OFFSET = 20  # 4, signed
TEMPERATURE_LIMIT = 31  # 1
PWM_LIMIT = 36  # 2
CURRENT_LIMIT = 38  # 2, 2.69 mA units
VELOCITY_LIMIT = 44  # 4
MAX_POSITION_LIMIT = 48  # 4
MIN_POSITION_LIMIT = 52  # 4
SHUTDOWN = 63  # 1
TORQUE_ENABLE = 64  # 1, EEPROM (addresses below 64) is writable only with torque off
LED = 65  # 1
STATUS_RETURN_LEVEL = 68  # 1
HARDWARE_ERROR_STATUS = 70  # 1
VELOCITY_I_GAIN = 76  # 2
VELOCITY_P_GAIN = 78  # 2
POSITION_D_GAIN = 80  # 2
POSITION_I_GAIN = 82  # 2
POSITION_P_GAIN = 84  # 2
FEEDFORWARD_2ND_GAIN = 88  # 2
FEEDFORWARD_1ST_GAIN = 90  # 2
BUS_WATCHDOG = 98  # 1, 20 ms units
GOAL_PWM = 100  # 2, signed
GOAL_CURRENT = 102  # 2, signed
GOAL_VELOCITY = 104  # 4, signed
PROFILE_ACCELERATION = 108  # 4
PROFILE_VELOCITY = 112  # 4
GOAL_POSITION = 116  # 4, signed
MOVING = 122  # 1
MOVING_STATUS = 123  # 1
PRESENT_PWM = 124  # 2, signed
PRESENT_CURRENT = 126  # 2, signed (present load on XL430)
PRESENT_VELOCITY = 128  # 4, signed
PRESENT_POSITION = 132  # 4, signed
PRESENT_INPUT_VOLTAGE = 144  # 2, 0.1 V
PRESENT_TEMPERATURE = 146  # 1

# Operating_Mode values
CURRENT_MODE, VELOCITY_MODE, POSITION_MODE, EXT_POSITION_MODE, CURRENT_BASED_POSITION_MODE, PWM_MODE = 0, 1, 3, 4, 5, 16

ERROR_MEANINGS = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}
ALERT_BIT = 0x80  # in the status error byte: read Hardware_Error_Status for the cause
HARDWARE_ERROR_BITS = {0: "input voltage", 2: "overheating", 3: "encoder", 4: "electrical shock", 5: "overload"}

# ----------------------------------------------------------------------------------------------------------
# Packet framing


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """ROBOTIS CRC-16 (polynomial 0x8005, init 0, not reflected, no final XOR), over the stuffed packet."""
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(data: bytes) -> bytes:
    """Add an FD after every FF FF FD, so the instruction/parameter field can never look like a header."""
    out = bytearray()
    for b in data:
        out.append(b)
        if out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(data: bytes) -> bytes:
    """Undo `stuff`: collapse every FF FF FD FD back to FF FF FD."""
    out = bytearray()
    i = 0
    while i < len(data):
        out.append(data[i])
        if out[-3:] == b"\xff\xff\xfd" and i + 1 < len(data) and data[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def make_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction (or status) packet: header, ID, length, stuffed INST + params, CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2  # + CRC
    packet = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    return packet + crc16(packet).to_bytes(2, "little")


def parse_status(packet: bytes) -> tuple[int, int, bytes]:
    """Check a status packet's header, length and CRC and return (id, error byte, unstuffed params).

    Raises ValueError when the packet is corrupt (the bus retries those)."""
    if len(packet) < 11 or not packet.startswith(HEADER):
        raise ValueError(f"bad header or too short: {packet.hex(' ')}")
    length = packet[5] | packet[6] << 8
    if length != len(packet) - 7:
        raise ValueError(f"length field {length} does not match {len(packet) - 7} bytes: {packet.hex(' ')}")
    if crc16(packet[:-2]) != int.from_bytes(packet[-2:], "little"):
        raise ValueError(f"bad CRC: {packet.hex(' ')}")
    body = unstuff(packet[7:-2])
    if body[0] != STATUS:
        raise ValueError(f"not a status packet (instruction 0x{body[0]:02X}): {packet.hex(' ')}")
    return packet[4], body[1], body[2:]


def to_signed(value: int, size: int) -> int:
    """Two's complement of a `size`-byte register (positions, velocities, currents, goals)."""
    bits = 8 * size
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


def _encode(value: int, size: int) -> bytes:
    """Little-endian `size` bytes; negative values go in as two's complement."""
    return (value & ((1 << 8 * size) - 1)).to_bytes(size, "little")


def describe_hardware_error(bits: int) -> str:
    """Names of the Hardware_Error_Status bits that are set."""
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits >> bit & 1]
    return ", ".join(names) or f"0x{bits:02X}"


# ----------------------------------------------------------------------------------------------------------
# The bus


class HardwareError(RuntimeError):
    """Anything that goes wrong talking to the real robot."""


class DynamixelError(HardwareError):
    """A servo answered with an error, did not answer, or kept answering garbage."""

    def __init__(self, message: str, servo_id: int | None = None, port: str | None = None, code: int | None = None):
        super().__init__(message)
        self.servo_id, self.port, self.code = servo_id, port, code


class _CorruptReply(Exception):
    """A reply that arrived broken (bad header, length or CRC): worth asking again."""


class DynamixelBus:
    """One Protocol 2.0 chain on one serial port (a U2D2 per arm). Not thread-safe: one caller per bus.

    `timeout` is how long to wait for each status packet (seconds; add the latency timer of the USB adapter,
    16 ms unless set to 1 ms by udev). Corrupt replies are retried `retries` times; silence is not."""

    def __init__(self, port: str, baudrate: int = 1_000_000, timeout: float = 0.05, retries: int = 2):
        self.port, self.baudrate, self.timeout, self.retries = port, baudrate, timeout, retries
        self._poll = min(timeout, 0.005)  # serial read granularity; the deadline is checked between reads
        self.ser = serial.Serial(port, baudrate, timeout=self._poll, write_timeout=1.0)
        self._rx = bytearray()

    def close(self) -> None:
        self.ser.close()

    def __enter__(self) -> "DynamixelBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- public instructions

    def ping(self, dxl_id: int) -> int:
        """The servo's model number (e.g. 1020 for XM430-W350); raises if it does not answer."""
        params = self._transact(dxl_id, PING, b"", [dxl_id])[dxl_id]
        self._check_length(dxl_id, params, 3)
        return params[0] | params[1] << 8

    def read(self, dxl_id: int, address: int, size: int) -> int:
        """An unsigned little-endian register value (use `to_signed` for signed registers)."""
        params = self._transact(dxl_id, READ, _encode(address, 2) + _encode(size, 2), [dxl_id],
                                allow_alert=address == HARDWARE_ERROR_STATUS)[dxl_id]
        self._check_length(dxl_id, params, size)
        return int.from_bytes(params, "little")

    def write(self, dxl_id: int, address: int, value: int, size: int) -> None:
        """Write a register and wait for the servo's acknowledgement (none for the broadcast ID)."""
        params = _encode(address, 2) + _encode(value, size)
        self._transact(dxl_id, WRITE, params, [] if dxl_id == BROADCAST_ID else [dxl_id])

    def sync_read(self, address: int, size: int, ids: Sequence[int]) -> dict[int, int]:
        """One packet out, one status per servo back: {id: unsigned value}."""
        params = _encode(address, 2) + _encode(size, 2) + bytes(ids)
        replies = self._transact(BROADCAST_ID, SYNC_READ, params, list(ids))
        for i, data in replies.items():
            self._check_length(i, data, size)
        return {i: int.from_bytes(replies[i], "little") for i in ids}

    def sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        """One packet, the same register on many servos; servos do not answer it."""
        params = _encode(address, 2) + _encode(size, 2)
        params += b"".join(bytes([i]) + _encode(v, size) for i, v in values.items())
        self._transact(BROADCAST_ID, SYNC_WRITE, params, [])

    def reboot(self, dxl_id: int) -> None:
        """Reboot a servo: the only way (besides power) to clear a hardware-error shutdown. Torque comes back off,
        and the servo takes a moment before it answers again."""
        self._transact(dxl_id, REBOOT, b"", [dxl_id])

    def hardware_error_status(self, dxl_id: int) -> int:
        """Hardware_Error_Status bits (see HARDWARE_ERROR_BITS); reading it does not raise on the alert."""
        return self.read(dxl_id, HARDWARE_ERROR_STATUS, 1)

    # ---- transport

    def _transact(self, dxl_id: int, instruction: int, params: bytes, reply_ids: Iterable[int],
                  allow_alert: bool = False) -> dict[int, bytes]:
        """Send one packet and collect one status from each of `reply_ids`, retrying on corrupt replies."""
        reply_ids = list(reply_ids)
        packet = make_packet(dxl_id, instruction, params)
        for attempt in range(self.retries + 1):
            if attempt:
                self._drain()
            self._flush()
            self.ser.write(packet)
            if not reply_ids:
                self.ser.flush()
                return {}
            try:
                replies = self._read_statuses(reply_ids)
            except _CorruptReply as e:
                reason = e
                continue
            for i in reply_ids:
                self._check_error(i, *replies[i], allow_alert=allow_alert)
            return {i: replies[i][1] for i in reply_ids}
        raise DynamixelError(f"servo {dxl_id} on {self.port}: corrupted reply after {self.retries + 1} attempts "
                             f"({reason})", servo_id=dxl_id, port=self.port)

    def _read_statuses(self, reply_ids: list[int]) -> dict[int, tuple[int, bytes]]:
        """{id: (error, params)} for each expected ID, in whatever order they arrive."""
        replies: dict[int, tuple[int, bytes]] = {}
        while len(replies) < len(reply_ids):
            waiting = [i for i in reply_ids if i not in replies]
            packet = self._read_packet(waiting[0])
            try:
                sid, error, data = parse_status(packet)
            except ValueError as e:
                raise _CorruptReply(str(e)) from None
            if sid not in waiting:
                raise _CorruptReply(f"reply from unexpected ID {sid}")
            replies[sid] = (error, data)
        return replies

    def _read_packet(self, waiting_for: int) -> bytes:
        """The next whole packet from the port; raise on silence (DynamixelError) or on garbage (_CorruptReply)."""
        deadline = time.monotonic() + self.timeout
        got_bytes = False
        while True:
            start = self._rx.find(HEADER)
            if start > 0:
                del self._rx[:start]
                start = 0
            elif start < 0 and len(self._rx) > 3:
                del self._rx[:-3]  # keep a possible partial header
            need = 1
            if start >= 0 and len(self._rx) >= 7:
                length = self._rx[5] | self._rx[6] << 8
                if not 4 <= length <= 1024:
                    del self._rx[:1]
                    raise _CorruptReply(f"implausible length {length}")
                if len(self._rx) >= 7 + length:
                    packet = bytes(self._rx[: 7 + length])
                    del self._rx[: 7 + length]
                    return packet
                need = 7 + length - len(self._rx)
            elif start >= 0:
                need = 7 - len(self._rx)
            if time.monotonic() > deadline:
                if got_bytes:
                    raise _CorruptReply("incomplete or headerless reply")
                raise DynamixelError(f"servo {waiting_for} on {self.port}: no answer within {self.timeout * 1e3:.0f} "
                                     "ms (powered? right ID and baud rate?)", servo_id=waiting_for, port=self.port)
            chunk = self.ser.read(need)
            got_bytes |= bool(chunk)
            self._rx += chunk

    def _flush(self) -> None:
        """Drop stale input so a late reply to an earlier packet is never taken for this one's."""
        self.ser.reset_input_buffer()
        self._rx.clear()

    def _drain(self) -> None:
        """Before a retry: wait until the other servos' replies to the failed attempt have stopped coming."""
        while self.ser.read(4096):
            pass

    def _check_error(self, dxl_id: int, error: int, data: bytes, allow_alert: bool) -> None:
        code = error & 0x7F
        if code:
            meaning = ERROR_MEANINGS.get(code, f"unknown error {code}")
            raise DynamixelError(f"servo {dxl_id} on {self.port}: {meaning} (status error 0x{error:02X})",
                                 servo_id=dxl_id, port=self.port, code=code)
        if error & ALERT_BIT and not allow_alert:
            try:
                cause = describe_hardware_error(self.hardware_error_status(dxl_id))
            except HardwareError:
                cause = "Hardware_Error_Status unreadable"
            raise DynamixelError(f"servo {dxl_id} on {self.port}: hardware error alert ({cause}); torque is off "
                                 "until it is rebooted", servo_id=dxl_id, port=self.port, code=ALERT_BIT)

    def _check_length(self, dxl_id: int, data: bytes, size: int) -> None:
        if len(data) != size:
            raise DynamixelError(f"servo {dxl_id} on {self.port}: expected {size} data bytes, got {len(data)}",
                                 servo_id=dxl_id, port=self.port)


# ----------------------------------------------------------------------------------------------------------
# --- Arms: ViperX 300 followers and WidowX 250 leaders
# Joint order [waist, shoulder, elbow, forearm_roll, wrist_angle, wrist_rotate, gripper]; the gripper is
# normalized, 0 = closed, 1 = open. Facts from spec/hardware.md sections 1, 2 and 7.

TICKS_PER_TURN, ZERO_TICKS = 4096, 2048  # X-series: 2048 ticks = 0 rad, 4096 ticks per turn
RAD_PER_S_PER_UNIT = 0.229 * 2 * math.pi / 60  # Present_Velocity unit is 0.229 rpm
MA_PER_UNIT = 2.69  # Present_Current unit (applied to XL430 load as well, as xs_sdk does)
JOINT_IDS = (1, 2, 4, 6, 7, 8, 9)  # master servos, one per joint; shadows follow their Secondary_ID
SHADOW_IDS = (3, 5)  # shoulder and elbow shadows: they get mode writes, never goals or torque
START_ARM_POSE = (0.0, -0.96, 1.16, 0.0, -0.3, 0.0)

MASTER_GRIPPER_JOINT_OPEN, MASTER_GRIPPER_JOINT_CLOSE = -0.8, -1.65  # leader gripper servo angle (rad)
PUPPET_GRIPPER_JOINT_OPEN, PUPPET_GRIPPER_JOINT_CLOSE = 1.4910, -0.6213  # follower gripper servo angle (rad)
PUPPET_GRIPPER_POSITION_OPEN, PUPPET_GRIPPER_POSITION_CLOSE = 0.05800, 0.01844  # follower finger position (m)
_PI = math.pi - 1e-5


def ticks_to_rad(ticks: int | float) -> float:
    return (ticks - ZERO_TICKS) * 2 * math.pi / TICKS_PER_TURN


def rad_to_ticks(rad: float) -> int:
    return round(rad * TICKS_PER_TURN / (2 * math.pi) + ZERO_TICKS)


@dataclass(frozen=True)
class ArmSpec:
    """What differs between the follower and the leader: limits, drive modes, the gripper's linkage and
    normalization. `gripper_position` holds the (open, close) finger positions in metres when the gripper is
    reported through its finger position (follower), else None (leader: through its servo angle)."""
    model: str
    joint_limits: tuple[tuple[float, float], ...]  # rad for the six joints, then (0, 1) for the gripper
    reversed_ids: tuple[int, ...]  # Drive_Mode bit 0 set
    gripper_joint: tuple[float, float]  # servo angle (rad) at (open, close)
    gripper_position: tuple[float, float] | None
    horn_radius: float  # gripper linkage (m): servo horn radius R and arm length L
    arm_length: float
    gripper_mode: int  # Operating_Mode of the gripper servo
    gripper_current_limit: int | None  # Current_Limit (2.69 mA units), written only where the mode uses it
    sleep_pose: tuple[float, ...]  # six joints (rad)


VX300S = ArmSpec(
    model="vx300s", reversed_ids=(2, 4, 7),
    joint_limits=((-_PI, _PI), (-1.850, 1.257), (-1.763, 1.606), (-_PI, _PI), (-1.868, 2.234), (-_PI, _PI), (0, 1)),
    gripper_joint=(PUPPET_GRIPPER_JOINT_OPEN, PUPPET_GRIPPER_JOINT_CLOSE),
    gripper_position=(PUPPET_GRIPPER_POSITION_OPEN, PUPPET_GRIPPER_POSITION_CLOSE), horn_radius=0.022,
    arm_length=0.036, gripper_mode=CURRENT_BASED_POSITION_MODE, gripper_current_limit=300,
    sleep_pose=(0.0, -1.7, 1.55, 0.0, 0.65, 0.0))
WX250S = ArmSpec(
    model="wx250s", reversed_ids=(3, 5, 7),
    joint_limits=((-_PI, _PI), (-1.885, 1.990), (-2.147, 1.606), (-_PI, _PI), (-1.745, 2.147), (-_PI, _PI), (0, 1)),
    gripper_joint=(MASTER_GRIPPER_JOINT_OPEN, MASTER_GRIPPER_JOINT_CLOSE), gripper_position=None,
    horn_radius=0.014, arm_length=0.024, gripper_mode=POSITION_MODE, gripper_current_limit=None,
    sleep_pose=(0.0, 0.66, -0.27, 0.0, 1.1, 0.0))


def finger_position(spec: ArmSpec, angle: float) -> float:
    """Left finger position (m) of the gripper's crank-slider linkage at a servo angle (rad)."""
    a = spec.horn_radius * math.sin(angle)
    c2 = spec.horn_radius ** 2 - a * a
    return a + math.sqrt(spec.arm_length ** 2 - c2)


def gripper_to_normalized(spec: ArmSpec, angle: float) -> float:
    """Servo angle -> 0 (closed) .. 1 (open): via the finger position on the follower (as recorded in qpos),
    via the angle itself on the leader (as recorded in actions)."""
    if spec.gripper_position is None:
        x, (open_, close) = angle, spec.gripper_joint
    else:
        x, (open_, close) = finger_position(spec, angle), spec.gripper_position
    return (x - close) / (open_ - close)


def normalized_to_gripper(spec: ArmSpec, g: float) -> float:
    """0 (closed) .. 1 (open) -> the servo angle to command, by the servo-angle constants."""
    open_, close = spec.gripper_joint
    return g * (open_ - close) + close


class Arm:
    """One arm on its own bus. `read` and `command` cost one packet each way, for the 50 Hz loop.

    `command` clamps to the joint limits and moves each joint at most `max_step` (rad, or normalized units
    for the gripper) from the previous command, so a bad action cannot throw the arm."""

    def __init__(self, bus: DynamixelBus, spec: ArmSpec, name: str, max_step: float = 0.1):
        self.bus, self.spec, self.name, self.max_step = bus, spec, name, max_step
        self.lower, self.upper = (np.array(b, dtype=float) for b in zip(*spec.joint_limits, strict=True))
        self.last_command: np.ndarray | None = None

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(qpos, qvel, effort), 7 each: rad, rad/s and mA; the gripper normalized (its velocity per second)."""
        block = self.bus.sync_read(PRESENT_CURRENT, 10, JOINT_IDS)  # current 126, velocity 128, position 132
        raw = [(to_signed(v >> 48 & 0xFFFFFFFF, 4), to_signed(v >> 16 & 0xFFFFFFFF, 4), to_signed(v & 0xFFFF, 2))
               for v in (block[i] for i in JOINT_IDS)]
        qpos = np.array([ticks_to_rad(p) for p, _, _ in raw])
        qvel = np.array([v * RAD_PER_S_PER_UNIT for _, v, _ in raw])
        effort = np.array([c * MA_PER_UNIT for _, _, c in raw])
        qpos[6] = gripper_to_normalized(self.spec, qpos[6])
        open_, close = self.spec.gripper_joint
        qvel[6] /= open_ - close
        return qpos, qvel, effort

    def command(self, q: Sequence[float]) -> None:
        """Goal positions for the 7 joints (gripper normalized), clamped and rate-bounded, in one sync write.
        The first command after start-up, torque or mode changes is bounded from where the arm is."""
        q = np.clip(np.asarray(q, dtype=float), self.lower, self.upper)
        if self.last_command is None:
            self.last_command = np.clip(self.read()[0], self.lower, self.upper)
        q = self.last_command + np.clip(q - self.last_command, -self.max_step, self.max_step)
        self.last_command = q
        angles = [*q[:6], normalized_to_gripper(self.spec, q[6])]
        self.bus.sync_write(GOAL_POSITION, 4, {i: rad_to_ticks(a) for i, a in zip(JOINT_IDS, angles, strict=True)})

    def torque(self, on: bool) -> None:
        """Torque on or off, addressed to the master IDs (their shadows act on their Secondary_ID)."""
        for i in JOINT_IDS:
            self.bus.write(i, TORQUE_ENABLE, int(on), 1)
        self.last_command = None  # the arm may have been moved by hand meanwhile

    def set_modes(self) -> None:
        """Drive and operating modes on every servo, shadows included: position for the joints, the spec's mode
        (current-based position with a current limit on the follower) for the gripper. These are EEPROM
        registers, so torque goes off first and stays off; call `torque(True)` after."""
        for i in (*JOINT_IDS, *SHADOW_IDS):
            self.bus.write(i, TORQUE_ENABLE, 0, 1)
        for i in (*JOINT_IDS, *SHADOW_IDS):
            gripper = i == JOINT_IDS[-1]
            self.bus.write(i, DRIVE_MODE, int(i in self.spec.reversed_ids), 1)
            self.bus.write(i, OPERATING_MODE, self.spec.gripper_mode if gripper else POSITION_MODE, 1)
            if gripper and self.spec.gripper_current_limit is not None:
                self.bus.write(i, CURRENT_LIMIT, self.spec.gripper_current_limit, 2)
        self.last_command = None

    def move_to(self, q: Sequence[float], duration: float, dt: float = 0.02) -> None:
        """Glide to `q` along a smooth (cosine) profile, one command every `dt` seconds; blocks for `duration`."""
        start = self.last_command if self.last_command is not None else self.read()[0]
        target = np.asarray(q, dtype=float)
        steps = max(1, round(duration / dt))
        t0 = time.monotonic()
        for k in range(1, steps + 1):
            s = (1 - math.cos(math.pi * k / steps)) / 2
            self.command(start + s * (target - start))
            time.sleep(max(0.0, t0 + k * dt - time.monotonic()))

    def sleep_pose(self, duration: float = 2.0) -> None:
        """Lower the arm to its rest pose (before torque off or power off), the gripper left where it is."""
        gripper = self.last_command[6] if self.last_command is not None else self.read()[0][6]
        self.move_to([*self.spec.sleep_pose, gripper], duration)


# ----------------------------------------------------------------------------------------------------------
# --- Tracer base over CAN
# AgileX protocol V2 (spec/hardware.md section 5): 500 kbit/s, 11-bit IDs, big-endian fields, DLC 8.

MOTION_COMMAND, CONTROL_MODE, FAULT_CLEAR = 0x111, 0x421, 0x441
SYSTEM_STATE, MOTION_STATE, ODOMETRY = 0x211, 0x221, 0x311
CAN_COMMAND_MODE = 0x01
FEEDBACK_TIMEOUT = 0.5  # the base publishes every 20 ms; this much silence means the link is gone
VEHICLE_STATES = {0: "normal", 1: "E-stop", 2: "exception"}
CONTROL_MODES = {0: "standby", 1: "CAN", 2: "serial", 3: "RC"}
TRACER_ERROR_MASKS = {
    0x0001: "battery under-voltage fault",
    0x0002: "battery under-voltage warning",
    0x0004: "RC signal lost",
    0x0008: "motor 1 communication",
    0x0010: "motor 2 communication",
    0x0020: "motor 3 communication",
    0x0040: "motor 4 communication",
    0x0080: "steering encoder",
    0x0100: "motor driver",
    0x0200: "high-level communication",
}


class TracerError(HardwareError):
    """The Tracer base reported a fault, or stopped talking, on a CAN channel."""

    def __init__(self, message: str, channel: str):
        super().__init__(f"Tracer on {channel}: {message}")
        self.channel = channel


@dataclass
class TracerState:
    """The latest 0x211 system state; `stamp` is time.monotonic() at reception."""

    vehicle_state: int = 0
    control_mode: int = 0
    battery: float = 0.0  # V
    error_code: int = 0
    stamp: float = 0.0


def describe_tracer_error(code: int) -> str:
    """Names of the error-code bits that are set."""
    return ", ".join(name for mask, name in TRACER_ERROR_MASKS.items() if code & mask) or f"0x{code:04X}"


def encode_motion(v: float, w: float) -> bytes:
    """0x111 payload: int16 mm/s, int16 0.001 rad/s, four zero bytes (no lateral/steering on a Tracer)."""
    return struct.pack(">hh4x", round(v * 1000), round(w * 1000))


def parse_system_state(data: bytes) -> TracerState:
    """0x211: vehicle state, control mode, battery (0.1 V), error code."""
    state, mode, battery, error = struct.unpack_from(">BBHH", data)
    return TracerState(state, mode, battery / 10, error, time.monotonic())


def parse_motion_state(data: bytes) -> tuple[float, float]:
    """0x221: measured (linear m/s, angular rad/s)."""
    v, w = struct.unpack_from(">hh", data)
    return v / 1000, w / 1000


def parse_odometry(data: bytes) -> tuple[float, float]:
    """0x311: cumulative (left, right) wheel travel in m."""
    left, right = struct.unpack_from(">ii", data)
    return left / 1000, right / 1000


class TracerBase:
    """The AgileX Tracer on CAN. A reader thread keeps the latest feedback; a watchdog thread sends zero
    velocity whenever `command` has not been called for `watchdog` seconds, so a stalled control loop stops
    the base well before the base's own 500 ms receive timeout does.

        with TracerBase("can0") as base:
            base.enable()
            base.command(0.2, 0.0)  # every control step, m/s and rad/s
            base.check()
    """

    def __init__(
        self,
        channel: str = "can0",
        interface: str = "socketcan",
        max_linear: float = 1.5,
        max_angular: float = 1.0,
        watchdog: float = 0.1,
        bus: can.BusABC | None = None,
    ):
        self.channel, self.max_linear, self.max_angular, self.watchdog = channel, max_linear, max_angular, watchdog
        try:
            self.bus = bus if bus is not None else can.Bus(interface=interface, channel=channel, bitrate=500000)
        except (can.CanError, OSError) as e:
            raise TracerError(f"cannot open the CAN interface ({e})", channel) from e
        self.state = TracerState()
        self._velocity, self._odometry = (0.0, 0.0), (0.0, 0.0)
        self.stamps = {SYSTEM_STATE: 0.0, MOTION_STATE: 0.0, ODOMETRY: 0.0}  # frame ID -> time.monotonic() received
        self._last_feedback = self._last_command = time.monotonic()
        self._send_lock, self._stop = threading.Lock(), threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._read_loop, self._watchdog_loop)]
        for t in self._threads:
            t.start()

    def _send(self, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            with self._send_lock:
                self.bus.send(msg)
        except can.CanError as e:
            raise TracerError(f"send of 0x{arbitration_id:03X} failed ({e})", self.channel) from e

    def enable(self) -> None:
        """Select CAN command mode (the RC, when on, still has priority)."""
        self._send(CONTROL_MODE, bytes([CAN_COMMAND_MODE]))

    def clear_faults(self) -> None:
        """0x441 with B0 = 0: clear all motor faults."""
        self._send(FAULT_CLEAR, bytes([0]))

    def command(self, v: float, w: float) -> None:
        """Drive at v m/s and w rad/s, clamped to the configured limits. Call every control step."""
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"non-finite base command ({v}, {w}); not sent, the watchdog stops the base")
        v = max(-self.max_linear, min(self.max_linear, v))
        w = max(-self.max_angular, min(self.max_angular, w))
        self._last_command = time.monotonic()
        self._send(MOTION_COMMAND, encode_motion(v, w))

    def velocity(self) -> tuple[float, float]:
        """Latest measured (linear m/s, angular rad/s)."""
        return self._velocity

    def odometry(self) -> tuple[float, float]:
        """Latest cumulative (left, right) wheel travel in m."""
        return self._odometry

    def check(self) -> None:
        """Raise TracerError on E-stop, an exception state, an error code, or 0.5 s without feedback."""
        silence = time.monotonic() - self._last_feedback
        if silence > FEEDBACK_TIMEOUT:
            raise TracerError(f"no feedback for {silence:.2f} s", self.channel)
        s = self.state
        if s.vehicle_state != 0:
            raise TracerError(f"vehicle state {VEHICLE_STATES.get(s.vehicle_state, s.vehicle_state)}", self.channel)
        if s.error_code:
            raise TracerError(f"error 0x{s.error_code:04X} ({describe_tracer_error(s.error_code)})", self.channel)

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError):
                return  # bus shut down; check() reports the silence
            if msg is None or len(msg.data) < 4:
                continue
            now = time.monotonic()
            if msg.arbitration_id == SYSTEM_STATE and len(msg.data) >= 6:
                self.state = parse_system_state(bytes(msg.data))
            elif msg.arbitration_id == MOTION_STATE:
                self._velocity = parse_motion_state(bytes(msg.data))
            elif msg.arbitration_id == ODOMETRY and len(msg.data) >= 8:
                self._odometry = parse_odometry(bytes(msg.data))
            else:
                continue
            self.stamps[msg.arbitration_id] = self._last_feedback = now

    def _watchdog_loop(self) -> None:
        while not self._stop.wait(0.02):  # the base expects 0x111 at 50 Hz
            if time.monotonic() - self._last_command > self.watchdog:
                try:
                    self._send(MOTION_COMMAND, encode_motion(0.0, 0.0))
                except TracerError:
                    pass  # keep trying; check() and the base's own timeout cover a dead bus

    def close(self) -> None:
        """Stop the base, stop the threads and shut the bus down."""
        if self._stop.is_set():
            return
        self._stop.set()
        for t in self._threads:
            t.join()
        try:
            self._send(MOTION_COMMAND, encode_motion(0.0, 0.0))
        finally:
            self.bus.shutdown()

    def __enter__(self) -> "TracerBase":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
