"""Dynamixel Protocol 2.0 for the arms' X-series servos: the control table, packet framing and `DynamixelBus`.

The layer under robot.py's arms: CRC-16 and byte stuffing, instruction and status packets, and a bus that
pings, reads, writes, sync-reads, sync-writes and reboots, retrying corrupt replies and naming the servo,
the port and the meaning of every error; plus the units of positions, velocities and currents. Facts
(addresses, codes, packet layout) are from spec/hardware.md section 4 and the ROBOTIS e-manual.

    with DynamixelBus("/dev/ttyDXL_puppet_left") as bus:
        print(bus.ping(1), ticks_to_rad(to_signed(bus.read(1, PRESENT_POSITION, 4), 4)))
"""

import contextlib
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence

import serial

try:
    import termios  # pyserial's POSIX backend lets termios.error (not an OSError) out of flushes
    PORT_ERRORS: tuple[type[Exception], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # Windows
    PORT_ERRORS = (serial.SerialException, OSError)

# ----------------------------------------------------------------------------------------------------------
# Instructions and the control table

BROADCAST_ID = 0xFE
READ_TIMEOUT = 0.05  # s a servo has to answer before it counts as silent (replies take about 1 ms at 1 Mbps)
# s a write may take before the port counts as failed. It only catches a port that takes no bytes: pyserial checks
# it after the bytes have gone out too, so a thread that a loaded machine kept from the CPU for longer than this
# sees a write that succeeded fail (at 1 s it did, under a training on both cores); a silent port's reads time
# out long before.
WRITE_TIMEOUT = 10.0
HEADER = b"\xff\xff\xfd\x00"  # FF FF FD, then a reserved 00
# Ports whose read deadlines count on another clock than time.monotonic: port -> f(bus) -> the clock of that bus.
# Only an emulated servo chain (tests/emulators.py) registers one. Its servos answer from a thread of this process
# through a pty, whose bytes the kernel hands on from a worker thread of its own, and on a loaded machine either
# may wait longer than a servo's timeout; so its clock stands still from a packet's sending (DynamixelBus.sent)
# until its answer has been read (DynamixelBus.received), and a servo counts as silent only once the emulator has
# had its turn and said nothing. A real port has none.
PORT_CLOCKS: dict[str, Callable[["DynamixelBus"], Callable[[], float]]] = {}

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
    """Anything that goes wrong talking to the real robot (robot.py's Tracer and camera errors are ones too)."""


class DynamixelError(HardwareError):
    """A servo answered with an error, did not answer, or kept answering garbage."""

    def __init__(self, message: str, servo_id: int | None = None, port: str | None = None, code: int | None = None):
        super().__init__(message)
        self.servo_id, self.port, self.code = servo_id, port, code


class _CorruptReply(Exception):
    """A reply that arrived broken (bad header, length or CRC): worth asking again. `servo_id`: whose it was."""

    def __init__(self, message: str, servo_id: int | None = None):
        super().__init__(message)
        self.servo_id = servo_id


class DynamixelBus:
    """One Protocol 2.0 chain on one serial port (a U2D2 per arm). Not thread-safe: one caller per bus.

    `timeout` is how long to wait for each status packet (seconds; add the latency timer of the USB adapter,
    16 ms unless set to 1 ms by udev). Corrupt replies are retried `retries` times; silence is not."""

    def __init__(self, port: str, baudrate: int = 1_000_000, timeout: float = READ_TIMEOUT, retries: int = 2):
        self.port, self.baudrate, self.timeout, self.retries = port, baudrate, timeout, retries
        self._poll = min(timeout, 0.005)  # serial read granularity; the deadline is checked between reads
        self.ser = serial.Serial(port, baudrate, timeout=self._poll, write_timeout=WRITE_TIMEOUT)
        self._rx = bytearray()
        self.sent = self.received = 0  # bytes written to the port and read from it
        clock = PORT_CLOCKS.get(port)
        self._clock = clock(self) if clock else time.monotonic  # what the read deadlines count on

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

    def reboot(self, dxl_id: int, boot_timeout: float = 2.0) -> None:
        """Reboot a servo: the only way (besides power) to clear a hardware-error shutdown. The servo answers
        before it reboots, so with the alert bit still set when a shutdown is why; then it is silent while it
        boots, so this pings until it answers again (at most `boot_timeout` s). Torque comes back off."""
        self._transact(dxl_id, REBOOT, b"", [dxl_id], allow_alert=True)
        deadline = time.monotonic() + boot_timeout
        while True:
            try:
                self.ping(dxl_id)
                return
            except DynamixelError as e:
                if time.monotonic() > deadline:
                    raise DynamixelError(f"servo {dxl_id} on {self.port}: no answer within {boot_timeout:.1f} s of "
                                         f"its reboot ({e})", servo_id=dxl_id, port=self.port) from e

    def broadcast_ping(self) -> dict[int, int]:
        """{ID: model number} of every servo on the bus, from one broadcast ping (for `python robot.py scan`)."""
        found: dict[int, int] = {}
        with self._port_errors(None):
            self._flush()
            self._send(make_packet(BROADCAST_ID, PING))
            while True:
                try:
                    sid, error, data = parse_status(self._read_packet(BROADCAST_ID))
                except DynamixelError:  # silence: every servo has answered
                    return found
                except (_CorruptReply, ValueError):
                    continue
                if len(data) >= 3:
                    found[sid] = data[0] | data[1] << 8

    def hardware_error_status(self, dxl_id: int) -> int:
        """Hardware_Error_Status bits (see HARDWARE_ERROR_BITS); reading it does not raise on the alert."""
        return self.read(dxl_id, HARDWARE_ERROR_STATUS, 1)

    # ---- transport

    def _transact(self, dxl_id: int, instruction: int, params: bytes, reply_ids: Iterable[int],
                  allow_alert: bool = False) -> dict[int, bytes]:
        """Send one packet and collect one status from each of `reply_ids`, retrying on corrupt replies."""
        reply_ids = list(reply_ids)
        packet = make_packet(dxl_id, instruction, params)
        with self._port_errors(dxl_id):
            return self._attempts(dxl_id, packet, reply_ids, allow_alert)

    @contextlib.contextmanager
    def _port_errors(self, dxl_id: int | None) -> Iterator[None]:
        """The port itself failing (its USB adapter unplugged: the OS reports an I/O error on every read and
        write) is a DynamixelError naming the port, so callers stop the robot as for any other fault."""
        try:
            yield
        except PORT_ERRORS as e:
            raise DynamixelError(f"serial port {self.port} failed ({e}): its USB adapter unplugged?",
                                 servo_id=None if dxl_id == BROADCAST_ID else dxl_id, port=self.port) from e

    def _attempts(self, dxl_id: int, packet: bytes, reply_ids: list[int], allow_alert: bool) -> dict[int, bytes]:
        for attempt in range(self.retries + 1):
            if attempt:
                self._drain()
            self._flush()
            self._send(packet)
            if not reply_ids:
                self.ser.flush()
                return {}
            try:
                replies = self._read_statuses(reply_ids)
            except _CorruptReply as e:
                reason, culprit = e, e.servo_id if e.servo_id is not None else dxl_id
                continue
            for i in reply_ids:
                self._check_error(i, *replies[i], allow_alert=allow_alert)
            return {i: replies[i][1] for i in reply_ids}
        raise DynamixelError(f"servo {culprit} on {self.port}: corrupted reply after {self.retries + 1} attempts "
                             f"({reason})", servo_id=culprit, port=self.port)

    def _read_statuses(self, reply_ids: list[int]) -> dict[int, tuple[int, bytes]]:
        """{id: (error, params)} for each expected ID, in whatever order they arrive."""
        replies: dict[int, tuple[int, bytes]] = {}
        while len(replies) < len(reply_ids):
            waiting = [i for i in reply_ids if i not in replies]
            packet = self._read_packet(waiting[0])
            try:
                sid, error, data = parse_status(packet)
            except ValueError as e:
                sid = packet[4] if len(packet) > 4 and packet[4] in waiting else waiting[0]
                raise _CorruptReply(str(e), sid) from None
            if sid not in waiting:
                raise _CorruptReply(f"reply from unexpected ID {sid}")
            replies[sid] = (error, data)
        return replies

    def _read_packet(self, waiting_for: int) -> bytes:
        """The next whole packet from the port; raise on silence (DynamixelError) or on garbage (_CorruptReply)."""
        deadline = self._clock() + self.timeout
        got_bytes = last_look = False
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
                    raise _CorruptReply(f"implausible length {length}", waiting_for)
                if len(self._rx) >= 7 + length:
                    packet = bytes(self._rx[: 7 + length])
                    del self._rx[: 7 + length]
                    return packet
                need = 7 + length - len(self._rx)
            elif start >= 0:
                need = 7 - len(self._rx)
            if self._clock() > deadline:
                # the deadline is on the servo's answer, not on how soon this process got to read it: a reply
                # that arrived in time while this thread waited for the CPU is in the port's buffer, so take what
                # is there once more before calling the servo silent
                waiting = 0 if last_look else self.ser.in_waiting
                last_look = True
                if waiting:
                    self._rx += self._take(waiting)
                    got_bytes = True
                    continue
                if got_bytes:
                    raise _CorruptReply("incomplete or headerless reply", waiting_for)
                raise DynamixelError(f"servo {waiting_for} on {self.port}: no answer within {self.timeout * 1e3:.0f} "
                                     "ms (powered? right ID and baud rate?)", servo_id=waiting_for, port=self.port)
            chunk = self._take(need)
            got_bytes |= bool(chunk)
            self._rx += chunk

    def _send(self, packet: bytes) -> None:
        self.sent += self.ser.write(packet) or 0

    def _take(self, size: int) -> bytes:
        """Up to `size` bytes, as soon as they are there or after the poll interval."""
        chunk = self.ser.read(size)
        self.received += len(chunk)
        return chunk

    def _flush(self) -> None:
        """Drop stale input so a late reply to an earlier packet is never taken for this one's."""
        self.ser.reset_input_buffer()
        self._rx.clear()

    def _drain(self) -> None:
        """Before a retry: wait until the other servos' replies to the failed attempt have stopped coming."""
        while self._take(4096):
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
# Units

TICKS_PER_TURN, ZERO_TICKS = 4096, 2048  # X-series: 2048 ticks = 0 rad, 4096 ticks per turn
RAD_PER_S_PER_UNIT = 0.229 * 2 * math.pi / 60  # Present_Velocity unit is 0.229 rpm
MA_PER_UNIT = 2.69  # Present_Current unit (applied to XL430 load as well, as xs_sdk does)


def ticks_to_rad(ticks: int | float) -> float:
    return (ticks - ZERO_TICKS) * 2 * math.pi / TICKS_PER_TURN


def rad_to_ticks(rad: float) -> int:
    return round(rad * TICKS_PER_TURN / (2 * math.pi) + ZERO_TICKS)
