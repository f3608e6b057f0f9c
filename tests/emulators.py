"""Emulated hardware for the tests: a chain of Dynamixel X-series servos behind a pseudo-terminal.

`EmulatedServoChain` opens a pty and answers Protocol 2.0 packets on it from a background thread, so
robot.DynamixelBus opens `chain.port` exactly as it opens a real U2D2. Each servo has its own control
table; faults (status errors, hardware alerts, silence, corrupted replies) can be injected per servo.

    with EmulatedServoChain([1, 2, 3]) as chain, DynamixelBus(chain.port) as bus:
        bus.ping(1)
"""

import math
import os
import select
import struct
import threading
import time
import tty
from collections.abc import Iterable

import can

import robot

XM430_W350 = 1020


class EmulatedServoChain:
    """Servos with the given IDs on one emulated serial port. `packets` lists every valid packet received,
    as (id, instruction, params). A servo whose torque is on reaches a written goal position at once."""

    def __init__(self, ids: Iterable[int], model: int = XM430_W350, table_size: int = 700):
        self.tables: dict[int, bytearray] = {}
        for i in sorted(ids):
            t = bytearray(table_size)
            t[robot.MODEL_NUMBER : robot.MODEL_NUMBER + 2] = model.to_bytes(2, "little")
            t[robot.FIRMWARE_VERSION] = 52
            t[robot.ID] = i
            t[robot.BAUD_RATE] = 3
            t[robot.OPERATING_MODE] = robot.POSITION_MODE
            t[robot.STATUS_RETURN_LEVEL] = 2
            t[robot.PRESENT_POSITION : robot.PRESENT_POSITION + 4] = (2048).to_bytes(4, "little")
            self.tables[i] = t
        self.packets: list[tuple[int, int, bytes]] = []
        self.reboots: dict[int, int] = {i: 0 for i in self.tables}
        self._fail: dict[int, int] = {}
        self._corrupt: dict[int, int] = {}
        self._silent: set[int] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    # ---- fault injection and inspection

    def fail_next(self, dxl_id: int, error_code: int) -> None:
        """The servo's next reply carries this status error, and it does not carry out the instruction."""
        with self._lock:
            self._fail[dxl_id] = error_code

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Trip Hardware_Error_Status: torque goes off and every reply has the alert bit until a reboot."""
        with self._lock:
            self.tables[dxl_id][robot.HARDWARE_ERROR_STATUS] = bits
            self.tables[dxl_id][robot.TORQUE_ENABLE] = 0

    def silence(self, dxl_id: int, silent: bool = True) -> None:
        """The servo stops (or resumes) answering, as if unplugged."""
        with self._lock:
            (self._silent.add if silent else self._silent.discard)(dxl_id)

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
        with self._lock:
            self.tables[dxl_id][address : address + size] = (value & ((1 << 8 * size) - 1)).to_bytes(size, "little")

    def count(self, instruction: int) -> int:
        """How many packets with this instruction arrived."""
        with self._lock:
            return sum(1 for p in self.packets if p[1] == instruction)

    def wait_for(self, instruction: int, n: int = 1, timeout: float = 1.0) -> bool:
        """Wait until n packets with this instruction have arrived (for packets that get no reply)."""
        deadline = time.monotonic() + timeout
        while self.count(instruction) < n:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.001)
        return True

    # ---- lifecycle

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self._master)
        os.close(self._slave)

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
            try:
                buf += os.read(self._master, 4096)
            except OSError:
                return
            while True:
                start = buf.find(robot.HEADER)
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
                if robot.crc16(packet[:-2]) != int.from_bytes(packet[-2:], "little"):
                    continue  # a real servo ignores a packet with a bad CRC
                body = robot.unstuff(packet[7:-2])
                with self._lock:
                    self.packets.append((packet[4], body[0], body[1:]))
                    replies = self._handle(packet[4], body[0], body[1:])
                if replies:
                    os.write(self._master, b"".join(replies))

    def _handle(self, dxl_id: int, inst: int, params: bytes) -> list[bytes]:
        """Carry out one instruction; return the status packets to send, in ID order."""
        if inst == robot.SYNC_READ and dxl_id == robot.BROADCAST_ID:
            return [self._reply(i, robot.READ, params[:4]) for i in params[4:] if i in self.tables]
        if inst == robot.SYNC_WRITE and dxl_id == robot.BROADCAST_ID:
            address, size = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            for k in range(4, len(params), 1 + size):
                i = params[k]
                if i in self.tables:
                    self._write(i, address, params[k + 1 : k + 1 + size])
            return []
        if dxl_id == robot.BROADCAST_ID:
            if inst == robot.WRITE:
                for i in self.tables:
                    self._write(i, int.from_bytes(params[0:2], "little"), params[2:])
                return []
            return [self._reply(i, inst, params) for i in self.tables]
        if dxl_id in self.tables:
            return [self._reply(dxl_id, inst, params)]
        return []

    def _reply(self, dxl_id: int, inst: int, params: bytes) -> bytes:
        """One servo's status packet for an instruction addressed to it (empty when it is silent)."""
        if dxl_id in self._silent:
            return b""
        table = self.tables[dxl_id]
        error, data = self._fail.pop(dxl_id, 0), b""
        if not error:
            if inst == robot.PING:
                data = bytes(table[0:2]) + bytes([table[robot.FIRMWARE_VERSION]])
            elif inst == robot.READ:
                address, size = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
                if address + size > len(table):
                    error = 7
                else:
                    data = bytes(table[address : address + size])
            elif inst == robot.WRITE:
                self._write(dxl_id, int.from_bytes(params[0:2], "little"), params[2:])
            elif inst == robot.REBOOT:
                self.reboots[dxl_id] += 1
                table[robot.HARDWARE_ERROR_STATUS] = 0
                table[robot.TORQUE_ENABLE] = 0
            else:
                error = 2
        if table[robot.HARDWARE_ERROR_STATUS]:
            error |= robot.ALERT_BIT
        packet = bytearray(robot.make_packet(dxl_id, robot.STATUS, bytes([error]) + data))
        if self._corrupt.get(dxl_id, 0) > 0:
            self._corrupt[dxl_id] -= 1
            packet[-1] ^= 0xFF
        return bytes(packet)

    def _write(self, dxl_id: int, address: int, data: bytes) -> None:
        table = self.tables[dxl_id]
        table[address : address + len(data)] = data
        if table[robot.TORQUE_ENABLE] and address == robot.GOAL_POSITION and len(data) == 4:
            table[robot.PRESENT_POSITION : robot.PRESENT_POSITION + 4] = data


# --- emulated Tracer


class EmulatedTracer:
    """An AgileX Tracer on a python-can virtual bus: obeys 0x421/0x111/0x441, integrates the commanded velocity
    into a planar pose and wheel odometry, stops after 500 ms without a command, and publishes 0x211, 0x221 and
    0x311 every 20 ms. `commands` lists every received (v, w) in m/s and rad/s."""

    TRACK = 0.5  # m between the wheels
    PERIOD = 0.02
    COMMAND_TIMEOUT = 0.5

    def __init__(self, channel: str):
        self.channel = channel
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.can_mode = False
        self.commands: list[tuple[float, float]] = []
        self.last_command: tuple[float, float] | None = None
        self.x = self.y = self.theta = 0.0
        self.left = self.right = 0.0  # m
        self.velocity = (0.0, 0.0)
        self.battery = 25.0
        self.fault_clears = 0
        self._estop, self._error = False, 0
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
            self._command_time = time.monotonic()

    def _step(self, dt: float) -> None:
        fresh = time.monotonic() - self._command_time < self.COMMAND_TIMEOUT
        if self.can_mode and fresh and not self._estop and self.last_command is not None:
            self.velocity = self.last_command
        else:
            self.velocity = (0.0, 0.0)
        v, w = self.velocity
        self.x += v * math.cos(self.theta) * dt
        self.y += v * math.sin(self.theta) * dt
        self.theta += w * dt
        self.left += (v - w * self.TRACK / 2) * dt
        self.right += (v + w * self.TRACK / 2) * dt

    def _publish(self, count: int) -> None:
        v, w = self.velocity
        state, mode = int(self._estop), int(self.can_mode)  # 1 = E-stop, 1 = CAN command mode
        frames = {
            robot.SYSTEM_STATE: struct.pack(">BBHHxB", state, mode, round(self.battery * 10), self._error, count % 256),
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
                    self._publish(count)
                    last, count = now, count + 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()

    def __enter__(self) -> "EmulatedTracer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
