"""Emulated hardware for the tests: a chain of Dynamixel X-series servos behind a pseudo-terminal.

`EmulatedServoChain` opens a pty and answers Protocol 2.0 packets on it from a background thread, so
dynamixel.DynamixelBus opens `chain.port` exactly as it opens a real U2D2. Each servo has its own control
table; faults (status errors, hardware alerts, silence, corrupted replies) can be injected per servo.

    with EmulatedServoChain([1, 2, 3]) as chain, DynamixelBus(chain.port) as bus:
        bus.ping(1)
"""

import contextlib
import math
import os
import select
import struct
import threading
import time
import tty
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import can
import cv2
import numpy as np
from can.interfaces.virtual import VirtualBus

import dynamixel
import robot
from episodes import CAMERA_NAMES

XM430_W350, XM540_W270, XL430_W250 = 1020, 1120, 1060
ZERO = 2048  # ticks at 0 rad: a reversed servo mirrors its positions about it
EEPROM_END = 64  # X-series control table: addresses below Torque_Enable (64) are EEPROM, writable with torque off
ACCESS_ERROR = 0x07  # Protocol 2.0 status error: e.g. a write to EEPROM while torque is on
OVERLOAD_BIT = 1 << 5  # Hardware_Error_Status: a sustained load beyond the servo's torque


# Protocol 2.0 framing, written here from the e-manual rather than imported from robot.py, so that a framing
# bug in the driver shows up as a servo that does not answer (or answers what the driver cannot parse).
_HEADER = b"\xff\xff\xfd\x00"


def _crc16(data: bytes) -> int:
    """CRC-16 as the e-manual defines it: polynomial 0x8005, initial value 0, bit by bit, most significant first."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = (crc << 1) ^ 0x8005 if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def _stuff(body: bytes) -> bytes:
    """Byte stuffing: FF FF FD inside instruction and parameters becomes FF FF FD FD."""
    return body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def _unstuff(body: bytes) -> bytes:
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def _status_packet(dxl_id: int, error: int, params: bytes) -> bytes:
    body = _stuff(bytes([0x55, error]) + params)
    head = _HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    return head + body + _crc16(head + body).to_bytes(2, "little")


class EmulatedServoChain:
    """Servos with the given IDs on one emulated serial port. `packets` lists every valid packet received,
    as (id, instruction, params). A servo whose torque is on reaches a written goal position at once."""

    def __init__(self, ids: Iterable[int], model: int | Mapping[int, int] = XM430_W350, table_size: int = 700,
                 latency: float = 0.0, baudrate: float | None = None, boot_time: float = 0.1,
                 coupled: Mapping[int, tuple[int, int]] | None = None):
        """`latency` (s) and `baudrate` delay each reply as a real bus would: the USB adapter's latency timer
        (1 ms with ALOHA's udev rule, 16 ms by default) plus 10 bits per byte on the wire. Off by default; each
        servo also waits its Return_Delay_Time (2 us units, 250 from the factory) before it answers.
        `boot_time` (s): after a Reboot a servo is silent, and ignores every instruction, while it boots.
        `coupled`: {shadow: (master, mount)}: a shadow drives its master's joint from the other side, so its
        shaft turns the other way, `mount` ticks apart (assembly tolerance).

        Each servo has a shaft angle in its bare frame; Present_Position reports it through the e-manual's
        formula, Present_Position = Actual_Position + Homing_Offset, in the direction Drive_Mode bit 0 sets.
        The offset counts in the bare frame whatever the direction (the e-manual: its sign is not reversed in
        Reverse Mode), so a reversed servo reports mirror(shaft + offset); a Homing_Offset outside +-1024 is
        ignored in position mode."""
        self.latency, self.baudrate, self.boot_time = latency, baudrate, boot_time
        self._booting: dict[int, float] = {}  # ID -> time.monotonic() when it answers again
        self.tables: dict[int, bytearray] = {}
        for i in sorted(ids):
            t = bytearray(table_size)
            m = model if isinstance(model, int) else model[i]
            t[dynamixel.MODEL_NUMBER : dynamixel.MODEL_NUMBER + 2] = m.to_bytes(2, "little")
            t[dynamixel.FIRMWARE_VERSION] = 52
            t[dynamixel.ID] = i
            t[dynamixel.BAUD_RATE] = 3
            t[dynamixel.OPERATING_MODE] = dynamixel.POSITION_MODE
            t[dynamixel.STATUS_RETURN_LEVEL] = 2
            t[dynamixel.SECONDARY_ID] = 255
            t[dynamixel.RETURN_DELAY_TIME] = 250
            t[dynamixel.PRESENT_POSITION : dynamixel.PRESENT_POSITION + 4] = (2048).to_bytes(4, "little")
            self.tables[i] = t
        self.packets: list[tuple[int, int, bytes]] = []
        self._counts: dict[int, int] = {}  # instruction -> packets received, for count() without a scan
        self.reboots: dict[int, int] = {i: 0 for i in self.tables}
        self.corrupted = 0  # replies sent with a broken CRC
        self._fail: dict[int, int] = {}
        self._corrupt: dict[int, int] = {}
        self._silent: set[int] = set()
        self._obstacles: dict[int, tuple[int, int]] = {}  # ID -> (ticks it cannot pass, the side it is on: +-1)
        self._shaft = {i: ZERO for i in self.tables}  # bare-frame encoder ticks
        self._coupled = dict(coupled or {})
        self.strain: dict[int, int] = {i: 0 for i in self._coupled}  # a shadow's worst |goal - where it is held|
        for master in {m for m, _ in self._coupled.values()}:
            self._turn(master, self._shaft[master])  # each shadow's shaft where its mounting puts it
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        # the read deadlines of a driver on this port count on a clock of the chain's (dynamixel.PORT_CLOCKS)
        self._clock_lock = threading.Lock()  # not self._lock, which a test may hold to stall the servos
        self._serving = False  # between taking bytes off the line and the last of their answers
        self._bus = None  # the newest driver on the port, its bytes sent and received counted
        self._bytes_in = 0  # bytes read off the line
        self._answer_base, self._answered = 0, 0  # the bus's bytes received when a packet came in; answers since
        dynamixel.PORT_CLOCKS[self.port] = self._clock_for
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    HOLD_LIMIT = 60.0  # s: a clock held this long goes on anyway, so that a bookkeeping slip is slow, not a hang

    def _clock_for(self, bus) -> Callable[[], float]:
        """The clock `bus` measures its read deadlines on: time.monotonic, less the time during which something
        was on its way that the emulator or the driver had not yet had the CPU to take in. That is a packet the
        driver sent that the emulator has not read yet (the kernel hands pty bytes on from a worker thread, which
        a loaded machine may not run for longer than a servo's timeout), one it is still answering, or an answer
        it wrote that the driver has not read yet. So a servo counts as silent only after the emulator has had
        its turn and said nothing, and one that answers is never late however loaded the machine. The wire delays
        the chain emulates (`latency`, `baudrate`, Return_Delay_Time) slow the answers but do not count either."""
        with self._clock_lock:
            self._bus, bytes_in_before = bus, self._bytes_in
        last, held, was_pending, since = time.monotonic(), 0.0, False, None

        def clock() -> float:
            nonlocal last, held, was_pending, since
            with self._clock_lock:
                now = time.monotonic()
                pending = (bus.sent > self._bytes_in - bytes_in_before or self._serving
                           or (bus is self._bus and bus.received - self._answer_base < self._answered))
                since = (since or last) if pending else None
                if (pending or was_pending) and now - (since or now) < self.HOLD_LIMIT:
                    held += now - last  # an interval that saw something on its way at either end stands still
                last, was_pending = now, pending
                return now - held
        return clock

    # ---- fault injection and inspection

    def fail_next(self, dxl_id: int, error_code: int) -> None:
        """The servo's next reply carries this status error, and it does not carry out the instruction."""
        with self._lock:
            self._fail[dxl_id] = error_code

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Trip Hardware_Error_Status: torque goes off and every reply has the alert bit until a reboot."""
        with self._lock:
            self.tables[dxl_id][dynamixel.HARDWARE_ERROR_STATUS] = bits
            self.tables[dxl_id][dynamixel.TORQUE_ENABLE] = 0

    def obstruct(self, dxl_id: int, ticks: int | None) -> None:
        """Put an object in a servo's way at `ticks` (e.g. between a gripper's fingers), on the far side from where
        the servo is: goals beyond it stop there, goals back away from it are reached. None takes it away."""
        with self._lock:
            if ticks is None:
                self._obstacles.pop(dxl_id, None)
                return
            table = self.tables[dxl_id]
            at = int.from_bytes(table[dynamixel.PRESENT_POSITION:dynamixel.PRESENT_POSITION + 4], "little",
                                signed=True)
            if at == ticks:
                raise ValueError(f"servo {dxl_id} is at {ticks} already: put the obstacle on one side of it")
            self._obstacles[dxl_id] = (ticks, 1 if at > ticks else -1)

    def silence(self, dxl_id: int, silent: bool = True) -> None:
        """The servo stops (or resumes) answering and acting on anything sent, as if unplugged."""
        with self._lock:
            (self._silent.add if silent else self._silent.discard)(dxl_id)

    def unplug(self, first_id: int | None = None) -> None:
        """Pull a cable. `first_id`: the one into that servo, so it and every servo after it on the daisy
        chain (the higher IDs) go silent. None: the USB adapter's, so the port is gone: like a tty whose device
        was removed, every read, write and flush of the driver's open port fails with an I/O error."""
        if first_id is not None:
            with self._lock:
                self._silent |= {i for i in self.tables if i >= first_id}
            return
        self._stop.set()
        self._thread.join(timeout=2)
        if self._master is not None:
            os.close(self._master)
            self._master = None

    def corrupt_next(self, dxl_id: int, times: int = 1) -> None:
        """The servo's next `times` replies arrive with a broken CRC."""
        with self._lock:
            self._corrupt[dxl_id] = times

    def inject(self, data: bytes) -> None:
        """Put raw bytes on the line, e.g. a late reply the driver must not mistake for a fresh one."""
        os.write(self._master, data)

    def get(self, dxl_id: int, address: int, size: int) -> int:
        with self._lock:
            return int.from_bytes(self.tables[dxl_id][address : address + size], "little")

    def set(self, dxl_id: int, address: int, value: int, size: int) -> None:
        """Set a register; Present_Position is set as a hand would: by turning the joint until it reads `value`."""
        with self._lock:
            if address == dynamixel.PRESENT_POSITION and size == 4:
                self._turn(dxl_id, self._to_shaft(dxl_id, dynamixel.to_signed(value & 0xFFFFFFFF, 4)))
                return
            self.tables[dxl_id][address : address + size] = (value & ((1 << 8 * size) - 1)).to_bytes(size, "little")

    def count(self, instruction: int) -> int:
        """How many packets with this instruction arrived."""
        with self._lock:
            return self._counts.get(instruction, 0)

    def wait_for(self, instruction: int, n: int = 1, timeout: float = 30.0) -> bool:
        """Wait until n packets with this instruction have arrived (for packets that get no reply). The timeout
        only catches a hang: the kernel and this thread may take their time on a loaded machine."""
        deadline = time.monotonic() + timeout
        while self.count(instruction) < n:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.001)
        return True

    # ---- lifecycle

    def close(self) -> None:
        self.unplug()
        os.close(self._slave)
        if dynamixel.PORT_CLOCKS.get(self.port) == self._clock_for:  # a later pty may get the same name
            del dynamixel.PORT_CLOCKS[self.port]

    def __enter__(self) -> "EmulatedServoChain":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the servos

    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.02)
            if not ready:
                continue
            self._serving = True  # before the read, which takes the bytes off the line
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                self._serving = False
                return
            with self._clock_lock:  # what the driver reads from now on answers these bytes
                self._bytes_in += len(chunk)
                self._answer_base, self._answered = (self._bus.received if self._bus else 0), 0
            buf += chunk
            while True:
                start = buf.find(_HEADER[:3])
                if start < 0:
                    del buf[:-3]
                    break
                del buf[:start]
                if len(buf) < 7:
                    break
                total = 7 + (buf[5] | buf[6] << 8)
                if len(buf) < total:
                    break
                packet = bytes(buf[:total])
                del buf[:total]
                if packet[3] != 0 or _crc16(packet[:-2]) != int.from_bytes(packet[-2:], "little"):
                    continue  # a real servo ignores a packet with a bad CRC (or a reserved byte not 0)
                body = _unstuff(packet[7:-2])
                with self._lock:
                    self.packets.append((packet[4], body[0], body[1:]))
                    self._counts[body[0]] = self._counts.get(body[0], 0) + 1
                    replies = self._handle(packet[4], body[0], body[1:])
                if replies:
                    data = b"".join(replies)
                    with self._lock:  # each replying servo first waits its Return_Delay_Time (2 us units)
                        delay = sum(self.tables[r[4]][dynamixel.RETURN_DELAY_TIME] * 2e-6 for r in replies if r)
                    if self.baudrate:
                        delay += 10 * (total + len(data)) / self.baudrate
                    if delay or self.latency:
                        time.sleep(self.latency + delay)
                    with self._clock_lock:
                        self._answered += len(data)
                    os.write(self._master, data)
            self._serving = False

    def _handle(self, dxl_id: int, inst: int, params: bytes) -> list[bytes]:
        """Carry out one instruction; return the status packets to send, in ID order."""
        if inst == dynamixel.SYNC_READ and dxl_id == dynamixel.BROADCAST_ID:
            return [self._reply(i, dynamixel.READ, params[:4]) for i in params[4:] if i in self.tables]
        if inst == dynamixel.SYNC_WRITE and dxl_id == dynamixel.BROADCAST_ID:
            address, size = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            for k in range(4, len(params), 1 + size):
                for i in self._listeners(params[k]):
                    self._write(i, address, params[k + 1 : k + 1 + size])
            return []
        if dxl_id == dynamixel.BROADCAST_ID:
            if inst == dynamixel.WRITE:
                for i in self.tables:
                    if i not in self._silent:
                        self._write(i, int.from_bytes(params[0:2], "little"), params[2:])
                return []
            return [self._reply(i, inst, params) for i in self.tables]
        replies = [self._reply(dxl_id, inst, params)] if dxl_id in self.tables else []
        if inst == dynamixel.WRITE:  # shadows carry out writes to their Secondary_ID too, silently
            for i in self._listeners(dxl_id, shadows_only=True):
                self._write(i, int.from_bytes(params[0:2], "little"), params[2:])
        return replies

    def _listeners(self, dxl_id: int, shadows_only: bool = False) -> list[int]:
        """The servo with this ID, and the shadows whose Secondary_ID it is (they act, but never reply)."""
        shadows = [i for i, t in self.tables.items() if t[dynamixel.SECONDARY_ID] == dxl_id and i != dxl_id]
        found = shadows if shadows_only else ([dxl_id] if dxl_id in self.tables else []) + shadows
        return [i for i in found if not self._is_booting(i) and i not in self._silent]

    def _is_booting(self, dxl_id: int) -> bool:
        return time.monotonic() < self._booting.get(dxl_id, 0.0)

    def _reply(self, dxl_id: int, inst: int, params: bytes) -> bytes:
        """One servo's status packet for an instruction addressed to it (empty when it is silent)."""
        if dxl_id in self._silent or self._is_booting(dxl_id):
            return b""
        table = self.tables[dxl_id]
        error, data = self._fail.pop(dxl_id, 0), b""
        alert = table[dynamixel.HARDWARE_ERROR_STATUS] != 0  # as the instruction arrives: a Reboot answers first
        if not error:
            if inst == dynamixel.PING:
                data = bytes(table[0:2]) + bytes([table[dynamixel.FIRMWARE_VERSION]])
            elif inst == dynamixel.READ:
                address, size = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
                if address + size > len(table):
                    error = 7
                else:
                    data = bytes(table[address : address + size])
            elif inst == dynamixel.WRITE:
                if not self._write(dxl_id, int.from_bytes(params[0:2], "little"), params[2:]):
                    error = ACCESS_ERROR
            elif inst == dynamixel.REBOOT:  # it replies, then reboots: the error clears and torque is off after
                self.reboots[dxl_id] += 1
                table[dynamixel.HARDWARE_ERROR_STATUS] = 0
                table[dynamixel.TORQUE_ENABLE] = 0
                self._booting[dxl_id] = time.monotonic() + self.boot_time
            else:
                error = 2
        if alert:
            error |= dynamixel.ALERT_BIT
        packet = bytearray(_status_packet(dxl_id, error, data))
        if self._corrupt.get(dxl_id, 0) > 0:
            self._corrupt[dxl_id] -= 1
            self.corrupted += 1
            packet[-1] ^= 0xFF
        return bytes(packet)

    def _write(self, dxl_id: int, address: int, data: bytes) -> bool:
        """Carry out a write; False (nothing written) for the EEPROM area while torque is on, as the e-manual
        says of every X-series servo (a Write then answers with an Access Error)."""
        table = self.tables[dxl_id]
        if address < EEPROM_END and table[dynamixel.TORQUE_ENABLE]:
            return False
        table[address : address + len(data)] = data
        if address <= dynamixel.HOMING_OFFSET + 3 and address + len(data) > dynamixel.DRIVE_MODE:
            self._report(dxl_id)  # the shaft stays; what it reads as changes
        if table[dynamixel.TORQUE_ENABLE] and address == dynamixel.GOAL_POSITION and len(data) == 4:
            self._move(dxl_id, int.from_bytes(data, "little", signed=True))
        return True

    # the shaft and what Present_Position reports of it

    def _offset(self, dxl_id: int) -> int:
        table = self.tables[dxl_id]
        offset = dynamixel.to_signed(int.from_bytes(table[dynamixel.HOMING_OFFSET:dynamixel.HOMING_OFFSET + 4],
                                                    "little"), 4)
        if table[dynamixel.OPERATING_MODE] == dynamixel.POSITION_MODE and abs(offset) > 1024:
            return 0  # the e-manual: invalid in a single-turn mode, ignored
        return offset

    def _reversed(self, dxl_id: int) -> bool:
        return bool(self.tables[dxl_id][dynamixel.DRIVE_MODE] & 1)

    def _to_shaft(self, dxl_id: int, present: int) -> int:
        bare = 2 * ZERO - present if self._reversed(dxl_id) else present
        return bare - self._offset(dxl_id)

    def _report(self, dxl_id: int) -> None:
        bare = self._shaft[dxl_id] + self._offset(dxl_id)
        present = 2 * ZERO - bare if self._reversed(dxl_id) else bare
        self.tables[dxl_id][dynamixel.PRESENT_POSITION:dynamixel.PRESENT_POSITION + 4] = \
            (present & 0xFFFFFFFF).to_bytes(4, "little")

    def _turn(self, dxl_id: int, shaft: int) -> None:
        """Turn a joint: this servo's shaft to `shaft`, and the shaft coupled to it the other way."""
        if dxl_id in self._coupled:  # a shadow: turning it turns its master's joint
            master, mount = self._coupled[dxl_id]
            dxl_id, shaft = master, 2 * ZERO - shaft + mount
        self._shaft[dxl_id] = shaft
        self._report(dxl_id)
        for shadow, (master, mount) in self._coupled.items():
            if master == dxl_id:
                self._shaft[shadow] = 2 * ZERO - shaft + mount
                self._report(shadow)

    def _move(self, dxl_id: int, goal: int) -> None:
        """Reach the goal at once, unless an obstacle lies on the way: then stop at it, pressing. In current-based
        position mode the push is held at Current_Limit (why ALOHA's grippers use that mode); in position mode
        the servo pushes until it trips its overload error and drops torque."""
        table = self.tables[dxl_id]
        stop, current = goal, 0
        obstacle, side = self._obstacles.get(dxl_id, (None, 0))
        if obstacle is not None and (goal - obstacle) * side < 0:  # a goal beyond it, from the side it is on
            stop = obstacle
            if table[dynamixel.OPERATING_MODE] == dynamixel.CURRENT_BASED_POSITION_MODE:
                limit = int.from_bytes(table[dynamixel.CURRENT_LIMIT:dynamixel.CURRENT_LIMIT + 2], "little")
                current = limit if goal > obstacle else -limit
            else:
                table[dynamixel.HARDWARE_ERROR_STATUS] |= OVERLOAD_BIT
                table[dynamixel.TORQUE_ENABLE] = 0
        table[dynamixel.PRESENT_CURRENT:dynamixel.PRESENT_CURRENT + 2] = (current & 0xFFFF).to_bytes(2, "little")
        if dxl_id in self._coupled:  # a shadow cannot move its joint alone: it strains against where it is held
            present = dynamixel.to_signed(int.from_bytes(table[dynamixel.PRESENT_POSITION:
                                                               dynamixel.PRESENT_POSITION + 4], "little"), 4)
            self.strain[dxl_id] = max(self.strain[dxl_id], abs(stop - present))
            return
        self._turn(dxl_id, self._to_shaft(dxl_id, stop))


# --- emulated Tracer


UNPLUGGED_CAN: set[str] = set()  # virtual CAN channels whose robot-computer adapter was pulled


def _unpluggable(method: Callable, what: str) -> Callable:
    """Wrap a VirtualBus method: on an unplugged channel it fails as SocketCAN's calls do once the interface is
    gone (ENODEV), except on the emulated Tracer's own bus, which is on the base's side of the pulled adapter."""
    def wrapper(self, *args, **kwargs):
        if self.channel_id in UNPLUGGED_CAN and not getattr(self, "base_side", False):
            raise can.CanOperationError(f"Failed to {what}: [Errno 19] No such device", error_code=19)
        return method(self, *args, **kwargs)
    return wrapper


VirtualBus.send = _unpluggable(VirtualBus.send, "transmit")
VirtualBus._recv_internal = _unpluggable(VirtualBus._recv_internal, "receive")


class EmulatedTracer:
    """An AgileX Tracer on a python-can virtual bus: obeys 0x421/0x111/0x441 (0x111 only in CAN command mode,
    never while its remote control is on), integrates the commanded velocity into a planar pose and wheel
    odometry, stops after 500 ms without a command, and publishes 0x211, 0x221 and 0x311 every 20 ms.
    `commands` lists every received (v, w) in m/s and rad/s."""

    TRACK = 0.5  # m between the wheels
    PERIOD = 0.02
    COMMAND_TIMEOUT = 0.5

    def __init__(self, channel: str):
        self.channel = channel
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.bus.base_side = True  # not on the robot computer: pulling its adapter leaves this bus alone
        self.can_mode = False
        self.commands: list[tuple[float, float]] = []
        self.command_times: list[float] = []  # time.monotonic() each command arrived
        self.last_command: tuple[float, float] | None = None
        self.x = self.y = self.theta = 0.0
        self.left = self.right = 0.0  # m
        self.velocity = (0.0, 0.0)
        self.pushed = (0.0, 0.0)  # what the operator's hands do to the base when it is not driven
        self.battery = 25.0
        self.fault_clears = 0
        self._estop, self._error, self._silent, self._remote = False, 0, False, False
        self._command_time = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def estop(self, pressed: bool = True) -> None:
        with self._lock:
            self._estop = pressed

    def set_error(self, code: int) -> None:
        with self._lock:
            self._error = code

    def silence(self, silent: bool = True) -> None:
        """Stop (or resume) publishing feedback, as a base whose CAN cable came loose."""
        with self._lock:
            self._silent = silent

    def unplug(self) -> None:
        """Pull the robot computer's USB-CAN adapter: every call on the driver's bus fails from now on."""
        UNPLUGGED_CAN.add(self.channel)

    def remote(self, on: bool = True) -> None:
        """Switch the RC transmitter on (or off): while on it has priority, the base reports RC mode (3) and
        ignores CAN commands; off, it is in CAN command mode once 0x421 selected it, standby (0) before."""
        with self._lock:
            self._remote = on

    @property
    def mode(self) -> int:
        return 3 if self._remote else 1 if self.can_mode else 0

    def push(self, v: float, w: float) -> None:
        """Backdrive the base: it moves at (v, w) while no fresh command drives it."""
        with self._lock:
            self.pushed = (v, w)

    def _receive(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        if msg.arbitration_id == robot.CONTROL_MODE and data[:1] == b"\x01":
            self.can_mode = True
        elif msg.arbitration_id == robot.FAULT_CLEAR:
            self.fault_clears += 1
            self._error = 0
        elif msg.arbitration_id == robot.MOTION_COMMAND and len(data) == 8:
            v, w = struct.unpack_from(">hh", data)
            self.last_command = (v / 1000, w / 1000)
            self.commands.append(self.last_command)
            self.command_times.append(time.monotonic())
            self._command_time = time.monotonic()

    def _step(self, dt: float) -> None:
        fresh = time.monotonic() - self._command_time < self.COMMAND_TIMEOUT
        if self.mode == 1 and fresh and not self._estop and self.last_command is not None:
            self.velocity = self.last_command
        else:
            self.velocity = self.pushed
        v, w = self.velocity
        self.x += v * math.cos(self.theta) * dt
        self.y += v * math.sin(self.theta) * dt
        self.theta += w * dt
        self.left += (v - w * self.TRACK / 2) * dt
        self.right += (v + w * self.TRACK / 2) * dt

    def _publish(self, count: int) -> None:
        v, w = self.velocity
        frames = {  # vehicle state 1 = E-stop; control mode 0 standby, 1 CAN, 3 RC
            robot.SYSTEM_STATE: struct.pack(">BBHHxB", int(self._estop), self.mode, round(self.battery * 10),
                                            self._error, count % 256),
            robot.MOTION_STATE: struct.pack(">hh4x", round(v * 1000), round(w * 1000)),
            robot.ODOMETRY: struct.pack(">ii", round(self.left * 1000), round(self.right * 1000)),
        }
        for arbitration_id, data in frames.items():
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def _serve(self) -> None:
        last, count = time.monotonic(), 0
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.002)
            with self._lock:
                if msg is not None:
                    self._receive(msg)
                now = time.monotonic()
                if now - last >= self.PERIOD:
                    self._step(now - last)
                    if not self._silent:
                        self._publish(count)
                    last, count = now, count + 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()
        UNPLUGGED_CAN.discard(self.channel)  # a later rig may get the same channel name

    def __enter__(self) -> "EmulatedTracer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- cameras, and a whole emulated Mobile ALOHA


def make_video(path: str | Path, frames: int, size: tuple[int, int] = (48, 64), fps: float = 60,
               textured: bool = False) -> Path:
    """An MJPG video to open as a camera. Frame i is flat gray (4 i) mod 256, so a reader can tell frames apart;
    `textured` adds a drifting pattern with detail, which costs a JPEG encoder about what a real scene does."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (size[1], size[0]))
    rng = np.random.default_rng(0)
    detail = rng.integers(0, 48, (*size, 3)).astype(np.float32) if textured else 0
    y, x = np.mgrid[: size[0], : size[1]].astype(np.float32)
    for i in range(frames):
        frame = np.full((*size, 3), 4 * i % 256, np.float32)
        if textured:
            frame = 100 + 60 * np.sin((x + 3 * i) / 23.0)[..., None] * np.cos(y / 17.0)[..., None] + detail
        writer.write(np.clip(frame, 0, 255).astype(np.uint8))
    writer.release()
    return Path(path)


class _EndingCapture:
    """A camera's video capture whose reads fail, as at the end of its file, once `ended` is set."""

    def __init__(self, cap):
        self.cap, self.ended = cap, threading.Event()

    def read(self):
        return (False, None) if self.ended.is_set() else self.cap.read()

    def __getattr__(self, name: str):
        return getattr(self.cap, name)


@contextlib.contextmanager
def cameras_opened(cameras: list) -> Iterator[None]:
    """Collect every robot.Camera opened inside (teleop.py opens its own), each with an `end()` that makes its video
    end now: its reads fail as at the end of the file, and the camera reports that. So a test can stop a camera at
    a step of the episode (EmulatedRig.operate's faults) rather than by the length of its video, which plays in
    wall-clock time from the opening, before an opening ceremony whose length a loaded machine stretches."""
    original = robot.Camera

    class Opened(original):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.cap = _EndingCapture(self.cap)
            cameras.append(self)

        def end(self) -> None:
            self.cap.ended.set()

    robot.Camera = Opened
    try:
        yield
    finally:
        robot.Camera = original


ARM_IDS = (*robot.JOINT_IDS, *robot.SHADOW_IDS)
SHADOWS = {3: (2, 23), 5: (4, -41)}  # shoulder and elbow shadows, mounted a little out of line with their masters
FOLLOWER_MODELS = {i: XM540_W270 for i in ARM_IDS} | {8: XM430_W350, 9: XM430_W350}
LEADER_MODELS = {i: XM430_W350 for i in ARM_IDS} | {8: XL430_W250, 9: XL430_W250}


def set_arm(chain: EmulatedServoChain, spec: robot.ArmSpec, q: Sequence[float]) -> None:
    """Put an emulated arm at joint angles q (7: six joints in rad, the gripper normalized), as a hand would."""
    angles = [*q[:6], robot.normalized_to_gripper(spec, q[6])]
    for i, a in zip(robot.JOINT_IDS, angles, strict=True):
        chain.set(i, dynamixel.PRESENT_POSITION, dynamixel.rad_to_ticks(a), 4)


def set_wheels(chain: EmulatedServoChain, v: float, w: float) -> None:
    """Spin emulated wheel-encoder servos (IDs 1 left, 2 right, mirrored) as the base moving at (v, w) would."""
    r, track = robot.WHEEL_RADIUS, robot.WHEEL_TRACK
    left, right = (v - w * track / 2) / r, (v + w * track / 2) / r  # wheel rad/s
    chain.set(1, dynamixel.PRESENT_VELOCITY, round(left / dynamixel.RAD_PER_S_PER_UNIT), 4)
    chain.set(2, dynamixel.PRESENT_VELOCITY, round(-right / dynamixel.RAD_PER_S_PER_UNIT), 4)


class EmulatedRig:
    """A whole Mobile ALOHA: four arms on four ptys, a Tracer on a virtual CAN bus, two wheel-encoder servos and
    three video-file cameras, with `config` pointing at all of them.

    `operate(leaders, base)` starts an emulated operator that plays its part of ALOHA's opening ceremony
    (squeezes the leader grippers once their torque is off) and then, once the leaders go limp, moves the
    leaders along leaders(t) -> (14,) and pushes the base at base(t) -> (v, w); `faults` are (t, callable) run
    at those times. t is the robot's time since: its control steps (`steps`) times robot.DT, not the wall
    clock's, so that whatever happens at t happens at the same step of the episode however fast the machine
    runs the control loop."""

    def __init__(self, folder: str | Path, image_size: tuple[int, int] = (48, 64),
                 video_seconds: float | Mapping[str, float] = 30,
                 base_velocity: str = "tracer", textured: bool = False, latency: float = 0.0,
                 baudrate: float | None = None):
        folder = Path(folder)
        bus = {"latency": latency, "baudrate": baudrate, "coupled": SHADOWS}
        self.arms = {"follower_left": EmulatedServoChain(ARM_IDS, FOLLOWER_MODELS, **bus),
                     "follower_right": EmulatedServoChain(ARM_IDS, FOLLOWER_MODELS, **bus),
                     "leader_left": EmulatedServoChain(ARM_IDS, LEADER_MODELS, **bus),
                     "leader_right": EmulatedServoChain(ARM_IDS, LEADER_MODELS, **bus)}
        self.wheels = EmulatedServoChain([1, 2], XM430_W350, latency=latency, baudrate=baudrate)
        self.channel = f"rig-{id(self)}"
        self.tracer = EmulatedTracer(self.channel)
        per_camera = isinstance(video_seconds, Mapping)  # {camera: seconds}, 30 s for the others
        lengths = {cam: video_seconds.get(cam, 30) if per_camera else video_seconds for cam in CAMERA_NAMES}
        self.videos = {cam: make_video(folder / f"{cam}.avi", round(60 * lengths[cam]), image_size, textured=textured)
                       for cam in CAMERA_NAMES}
        self.config = robot.RobotConfig(
            **{name: chain.port for name, chain in self.arms.items()},
            cameras={cam: str(path) for cam, path in self.videos.items()}, camera_size=list(image_size),
            can_channel=self.channel, can_interface="virtual", base_velocity=base_velocity,
            wheels_port=self.wheels.port, move_seconds=0.1,
            camera_timeout=5.0)  # a camera thread a loaded machine holds up is no stalled camera
        self.started = threading.Event()  # set when the operator starts teleoperating
        self.times: list[float] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def write_config(self, path: str | Path) -> Path:
        self.config.save(path)
        return Path(path)

    def operate(self, leaders: Callable[[float], np.ndarray], base: Callable[[float], tuple[float, float]],
                faults: Sequence[tuple[float, Callable[[], None]]] = ()) -> None:
        self._thread = threading.Thread(target=self._operate, args=(leaders, base, sorted(faults, key=lambda f: f[0])),
                                        daemon=True)
        self._thread.start()

    def _ceremony_waits(self) -> bool:
        """Both leaders stiff but for their grippers: the opening ceremony waits for the squeeze."""
        torque = dynamixel.TORQUE_ENABLE
        return all(c.get(robot.JOINT_IDS[-1], torque, 1) == 0 and c.get(1, torque, 1) == 1
                   for c in (self.arms["leader_left"], self.arms["leader_right"]))

    @property
    def steps(self) -> int:
        """Control steps the robot has taken (on the real-robot path and with the real leaders in sim alike):
        each step reads the left leader's joints in one sync read, and nothing else sync-reads it while the
        leaders are limp for teleoperation. Counted from the start; `operate` counts from teleoperation's."""
        return self.arms["leader_left"].count(dynamixel.SYNC_READ)

    def _operate(self, leaders, base, faults) -> None:
        left, right = self.arms["leader_left"], self.arms["leader_right"]
        while not self._stop.is_set():  # each episode: the ceremony, then teleoperation until the leaders stiffen
            since = None  # the ceremony's wait lasts; the same register state in passing between writes does not
            while not self._stop.is_set() and (since is None or time.monotonic() - since < 0.1):
                since = (since or time.monotonic()) if self._ceremony_waits() else None
                time.sleep(0.002)
            for chain in (left, right):  # squeeze
                closed = dynamixel.rad_to_ticks(robot.MASTER_GRIPPER_JOINT_CLOSE)
                chain.set(robot.JOINT_IDS[-1], dynamixel.PRESENT_POSITION, closed, 4)
            while not self._stop.is_set() and (left.get(1, dynamixel.TORQUE_ENABLE, 1)
                                               or right.get(1, dynamixel.TORQUE_ENABLE, 1)):
                time.sleep(0.002)
            first, done, pending = self.steps, None, list(faults)
            self.started.set()
            while not self._stop.is_set() and not left.get(1, dynamixel.TORQUE_ENABLE, 1):
                step = self.steps - first
                if step != done:  # the robot read the leaders: where they and the base are for the next step
                    t, done = step * robot.DT, step
                    q = np.asarray(leaders(t), dtype=float)
                    set_arm(left, robot.WX250S, q[:7])
                    set_arm(right, robot.WX250S, q[7:14])
                    v, w = base(t)
                    self.tracer.push(v, w)
                    set_wheels(self.wheels, v, w)
                    while pending and pending[0][0] <= t:
                        pending.pop(0)[1]()
                    self.times.append(t)
                time.sleep(0.002)
            self.tracer.push(0.0, 0.0)
            set_wheels(self.wheels, 0.0, 0.0)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        for chain in (*self.arms.values(), self.wheels):
            chain.close()
        self.tracer.close()

    def __enter__(self) -> "EmulatedRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
