"""The Dynamixel adapter: smart servos (X series, protocol 2.0) winding the tendons on drums,
through the ROBOTIS ``dynamixel-sdk`` (unchanged).

Everything it needs comes from the robot description: each tendon's ``servo_id`` (and
``servo_reverse``), and the ``[drive]`` table (docs/robot-descriptions.md): ``drum_radius``,
``control`` (``position``: tendon displacement, m; ``current``: tendon tension, N, needs
``torque_constant``), ``baud``, ``ticks_per_rev``, ``zero_position``, ``current_unit``.

Per control tick: one SYNC_WRITE of every goal (Goal Position 116, 4 bytes, or Goal Current 102,
2 bytes) and one SYNC_READ of Present Current/Velocity/Position (126..135, 10 bytes), so a tick
is two bus transactions whatever the number of servos. The sync read is issued through the
packet handler (``syncReadTx`` + ``readRx``) rather than ``GroupSyncRead`` because only that way
the status packets' error byte is seen: a hardware alert (bit 7) makes the adapter read Hardware
Error Status (70) and raise :class:`AdapterFault` naming the servo, tendon and error; the
executor then stops safely, which here means: hold the last setpoint, then torque off (unless
``[drive] torque_off_on_stop = false``).

On connect: ping every servo (model number), check the operating mode (set it with torque off
when it differs: the mode lives in EEPROM, which is locked while torque is on), refuse servos
already in hardware error, torque on, read the present state. ``crp execute --adapter
dynamixel:/dev/ttyUSB0``.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from robots.adapters.base import Adapter, AdapterFault, Feedback
from robots.errors import ModelInputError

ADDR_MODE, ADDR_TORQUE, ADDR_HW_ERROR = 11, 64, 70
ADDR_GOAL_CURRENT, ADDR_GOAL_POSITION, ADDR_PRESENT = 102, 116, 126
PRESENT_LEN = 10                         # current (2) + velocity (4) + position (4)
MODES = {"current": 0, "position": 3}
HW_ERRORS = {0x01: "input voltage", 0x04: "overheating", 0x08: "motor encoder", 0x10: "electrical shock",
             0x20: "overload"}
RESULT_ERRORS = {1: "result fail", 2: "instruction error", 3: "CRC error", 4: "data range", 5: "data length",
                 6: "data limit", 7: "access error"}


def _hw_text(bits: int) -> str:
    names = [name for bit, name in HW_ERRORS.items() if bits & bit]
    return ", ".join(names) or f"0x{bits:02x}"


class DynamixelAdapter(Adapter):
    """Servos on ``port`` (e.g. /dev/ttyUSB0, or a pseudo-terminal in tests) for ``robot``."""

    kind = "dynamixel"
    spec = "dynamixel:PORT"
    example = "dynamixel:/dev/ttyUSB0"

    @classmethod
    def add_arguments(cls, group: argparse._ArgumentGroup) -> None:
        """No options of its own: servo ids and drum radius come from the robot description
        ([drive], docs/dynamixel.md); the bus is a serial line and answers within --serial-timeout."""

    @classmethod
    def from_args(cls, arg: str, robot: Any, args: argparse.Namespace) -> "DynamixelAdapter":
        return cls(arg, robot, timeout_s=args.serial_timeout)

    def __init__(self, port: str, robot: Any, *, timeout_s: float | None = None, baud: int | None = None,
                 control: str | None = None) -> None:
        self.port_name = port
        self.robot = robot
        self.where = f"dynamixel {port}"
        drive = dict(getattr(robot, "drive", {}) or {})
        tendons = list(getattr(robot, "tendons", ()))
        if not tendons:
            raise ModelInputError(f"{self.where}: robot '{getattr(robot, 'name', robot)}' has no tendons to drive")
        missing = [t.name for t in tendons if t.servo_id is None]
        if missing:
            raise ModelInputError(f"{self.where}: tendon '{missing[0]}' of robot '{robot.name}' has no servo_id; "
                               "give every [[tendons]] a servo_id (docs/robot-descriptions.md, [drive])")
        if not drive.get("drum_radius"):
            raise ModelInputError(f"{self.where}: robot '{robot.name}' has no [drive] drum_radius (m): needed to turn "
                               "servo angles into tendon displacements")
        self.names = [t.name for t in tendons]
        self.ids = [int(t.servo_id) for t in tendons]
        self.sign = np.array([-1.0 if t.servo_reverse else 1.0 for t in tendons])
        self.radius = float(drive["drum_radius"])
        self.control = control or drive.get("control") or ("current" if robot.actuation == "tension" else "position")
        if self.control not in MODES:
            raise ModelInputError(f"{self.where}: control {self.control!r} unknown; allowed: {', '.join(MODES)}")
        self.actuation = "tension" if self.control == "current" else "displacement"
        if self.control == "current" and not drive.get("torque_constant"):
            raise ModelInputError(f"{self.where}: current control needs [drive] torque_constant (N m/A) of robot "
                               f"'{robot.name}' to turn tensions into currents")
        self.kt = float(drive.get("torque_constant") or 0.0)
        self.baud = int(baud or drive.get("baud") or 1000000)
        self.ticks_per_rad = float(drive.get("ticks_per_rev") or 4096) / (2 * math.pi)
        self.zero = float(drive.get("zero_position", 2048) if drive.get("zero_position") is not None else 2048)
        self.current_unit = float(drive.get("current_unit") or 0.00269)
        self.torque_off_on_stop = bool(drive.get("torque_off_on_stop", True))
        self.latency_timer_ms = float(drive.get("latency_timer_ms") or 16.0)
        self.fast_sync_read = bool(drive.get("fast_sync_read", False))
        self.timeout_s = timeout_s          # unused: answers time out in the SDK ([drive] latency_timer_ms)
        self.read_block_s = 0.002
        self.port = None
        self.ph = None
        self._seq = -1
        self.models: dict[int, int] = {}
        self.torque_confirmed_off: bool | None = None
        self.clock = time.monotonic

    # -- unit conversion ---------------------------------------------------------------------
    def to_raw(self, values: np.ndarray) -> np.ndarray:
        """SI setpoints -> goal register values (ticks, or current units)."""
        v = np.asarray(values, dtype=float) * self.sign
        if self.control == "position":
            return np.rint(self.zero + v / self.radius * self.ticks_per_rad).astype(np.int64)
        return np.rint(v * self.radius / self.kt / self.current_unit).astype(np.int64)

    def from_raw(self, position: np.ndarray, current: np.ndarray) -> np.ndarray:
        if self.control == "position":
            return (np.asarray(position, dtype=float) - self.zero) / self.ticks_per_rad * self.radius * self.sign
        return np.asarray(current, dtype=float) * self.current_unit * self.kt / self.radius * self.sign

    # -- bus helpers -------------------------------------------------------------------------
    def _servo(self, i: int) -> str:
        return f"servo {self.ids[i]} ({self.names[i]})"

    def _check(self, i: int, result: int, error: int, what: str) -> None:
        from dynamixel_sdk import COMM_SUCCESS

        if result != COMM_SUCCESS:
            raise AdapterFault(f"{self.where}: {self._servo(i)}: {what}: {self.ph.getTxRxResult(result)}")
        if error & 0x80:
            self._hardware_fault(i, what)
        if error & 0x7F:
            raise AdapterFault(f"{self.where}: {self._servo(i)}: {what}: "
                               f"{RESULT_ERRORS.get(error & 0x7F, f'error {error & 0x7F}')}")

    def _hardware_fault(self, i: int, what: str) -> None:
        bits, result, _ = self.ph.read1ByteTxRx(self.port, self.ids[i], ADDR_HW_ERROR)
        from dynamixel_sdk import COMM_SUCCESS

        detail = _hw_text(bits) if result == COMM_SUCCESS else "status unreadable"
        raise AdapterFault(f"{self.where}: {self._servo(i)}: hardware error: {detail} (during {what})")

    def _sync_write(self, address: int, size: int, values) -> None:
        from dynamixel_sdk import COMM_SUCCESS

        param = []
        for sid, v in zip(self.ids, values):
            param.append(sid)
            param += list(int(v).to_bytes(size, "little", signed=True))
        result = self.ph.syncWriteTxOnly(self.port, address, size, param, len(param))
        if result != COMM_SUCCESS:
            raise AdapterFault(f"{self.where}: sync write of {len(self.ids)} servos failed: "
                               f"{self.ph.getTxRxResult(result)}")

    def _fast_sync_read(self) -> tuple[np.ndarray, np.ndarray]:
        """The same through FAST_SYNC_READ: one status packet for all servos (X series firmware
        >= 45), with each servo's error byte inside it."""
        from dynamixel_sdk import BROADCAST_ID, COMM_SUCCESS

        n = len(self.ids)
        result = self.ph.syncReadTx(self.port, ADDR_PRESENT, PRESENT_LEN, list(self.ids), n, True)
        if result != COMM_SUCCESS:
            raise AdapterFault(f"{self.where}: fast sync read request failed: {self.ph.getTxRxResult(result)}")
        data, result, _ = self.ph.fastSyncReadRx(self.port, BROADCAST_ID, (PRESENT_LEN + 4) * n)
        if result != COMM_SUCCESS:
            raise AdapterFault(f"{self.where}: no answer to fast sync read of servos {self.ids}: "
                               f"{self.ph.getTxRxResult(result)} "
                               "(a servo unpowered, or firmware without fast sync read?)")
        raw = bytes(data)
        pos, cur = np.empty(n), np.empty(n)
        step = PRESENT_LEN + 4
        for i, sid in enumerate(self.ids):
            seg = raw[i * step:(i + 1) * step]
            if len(seg) < PRESENT_LEN + 2 or seg[1] != sid:
                raise AdapterFault(f"{self.where}: fast sync read: answer for servo {sid} missing or out of order")
            if seg[0] & 0x80:
                self._hardware_fault(i, "fast sync read")
            cur[i] = int.from_bytes(seg[2:4], "little", signed=True)
            pos[i] = int.from_bytes(seg[8:12], "little", signed=True)
        return pos, cur

    def _sync_read(self) -> tuple[np.ndarray, np.ndarray]:
        """Present position (ticks) and current (units) of every servo: one SYNC_READ."""
        from dynamixel_sdk import COMM_SUCCESS

        if self.fast_sync_read:
            return self._fast_sync_read()

        result = self.ph.syncReadTx(self.port, ADDR_PRESENT, PRESENT_LEN, list(self.ids), len(self.ids), False)
        if result != COMM_SUCCESS:
            raise AdapterFault(f"{self.where}: sync read request failed: {self.ph.getTxRxResult(result)}")
        pos = np.empty(len(self.ids))
        cur = np.empty(len(self.ids))
        for i, sid in enumerate(self.ids):
            data, result, error = self.ph.readRx(self.port, sid, PRESENT_LEN)
            if result != COMM_SUCCESS:
                raise AdapterFault(f"{self.where}: {self._servo(i)}: no answer to sync read: "
                                   f"{self.ph.getTxRxResult(result)} (servo unpowered or cable off?)")
            if error & 0x80:
                self._hardware_fault(i, "sync read")
            raw = bytes(data)
            cur[i] = int.from_bytes(raw[0:2], "little", signed=True)
            pos[i] = int.from_bytes(raw[6:10], "little", signed=True)
        return pos, cur

    def _write1(self, i: int, address: int, value: int, what: str) -> None:
        result, error = self.ph.write1ByteTxRx(self.port, self.ids[i], address, value)
        self._check(i, result, error, what)

    # -- Adapter interface -------------------------------------------------------------------
    def connect(self) -> Feedback:
        import dynamixel_sdk.port_handler as sdk_port
        from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

        # The SDK's answer timeout is 2 x LATENCY_TIMER + 2 ms (+ transfer); ROBOTIS documents this
        # constant as the one to match to the adapter's USB latency timer.
        sdk_port.LATENCY_TIMER = self.latency_timer_ms
        self.port = PortHandler(self.port_name)
        try:
            opened = self.port.openPort() and self.port.setBaudRate(self.baud)
        except Exception as exc:   # pyserial raises SerialException / OSError
            self.port = None
            raise AdapterFault(f"{self.where}: cannot open: {exc}") from None
        if not opened:
            self.close()
            raise AdapterFault(f"{self.where}: cannot open at {self.baud} baud (unsupported rate?)")
        # The SDK polls a non-blocking port while it waits for a status packet (a core spinning,
        # competing with everything else on the PC); it asks for exactly the bytes it still
        # needs, so a short read timeout lets it sleep in select() instead. Its own packet
        # timeout still applies.
        self.port.ser.timeout = self.read_block_s
        self.ph = PacketHandler(2.0)
        for i, sid in enumerate(self.ids):
            for _ in range(3):      # a servo that has just powered up can miss the first ping
                model, result, error = self.ph.ping(self.port, sid)
                if result == COMM_SUCCESS:
                    break
            if result != COMM_SUCCESS:
                why = self.ph.getTxRxResult(result)
                self.close()
                raise AdapterFault(f"{self.where}: {self._servo(i)} does not answer ping at {self.baud} baud: {why}")
            self.models[sid] = int(model)
            bits, result, error = self.ph.read1ByteTxRx(self.port, sid, ADDR_HW_ERROR)
            if result == COMM_SUCCESS and bits:
                self.close()
                raise AdapterFault(f"{self.where}: {self._servo(i)} is in hardware error ({_hw_text(bits)}); "
                                   "clear it (reboot the servo) before connecting")
        want = MODES[self.control]
        try:
            for i, sid in enumerate(self.ids):
                mode, result, error = self.ph.read1ByteTxRx(self.port, sid, ADDR_MODE)
                self._check(i, result, error, "read operating mode")
                if mode != want:
                    self._write1(i, ADDR_TORQUE, 0, "torque off to set the operating mode")
                    self._write1(i, ADDR_MODE, want, f"set operating mode {want} ({self.control})")
            pos, cur = self._sync_read()
            if self.control == "position":
                self._sync_write(ADDR_GOAL_POSITION, 4, pos)     # hold where it is: no jump at torque on
            else:
                self._sync_write(ADDR_GOAL_CURRENT, 2, np.zeros(len(self.ids)))
            for i in range(len(self.ids)):
                self._write1(i, ADDR_TORQUE, 1, "torque on")
            pos, cur = self._sync_read()
        except AdapterFault:
            self._torque_off()
            self.close()
            raise
        return Feedback(t=self.clock(), seq=-1, actuators=self.from_raw(pos, cur),
                        info={"position_ticks": pos.tolist(), "current_units": cur.tolist()})

    def send(self, seq: int, setpoint: np.ndarray) -> None:
        if self.ph is None:
            raise AdapterFault(f"{self.where}: send before connect")
        values = np.asarray(setpoint, dtype=float).reshape(-1)
        if values.size != len(self.ids) or not np.all(np.isfinite(values)):
            raise AdapterFault(f"{self.where}: setpoint must be {len(self.ids)} finite values, got {values.tolist()}")
        raw = self.to_raw(values)
        if self.control == "position":
            self._sync_write(ADDR_GOAL_POSITION, 4, raw)
        else:
            self._sync_write(ADDR_GOAL_CURRENT, 2, np.clip(raw, -32768, 32767))
        self._seq = int(seq)

    def read(self) -> Feedback:
        if self.ph is None:
            raise AdapterFault(f"{self.where}: read before connect")
        pos, cur = self._sync_read()
        return Feedback(t=self.clock(), seq=self._seq, actuators=self.from_raw(pos, cur))

    def _torque_off(self) -> bool:
        """Torque off on every servo in one SYNC_WRITE (no answers needed, so it reaches the live
        servos even when one is dead), then read Torque Enable back; one retry. True when every
        servo confirmed."""
        from dynamixel_sdk import COMM_SUCCESS

        for _ in range(2):
            try:
                self._sync_write(ADDR_TORQUE, 1, [0] * len(self.ids))
                if self.ph.syncReadTx(self.port, ADDR_TORQUE, 1, list(self.ids), len(self.ids), False) != COMM_SUCCESS:
                    continue
                on = []
                for sid in self.ids:
                    data, result, _ = self.ph.readRx(self.port, sid, 1)
                    if result != COMM_SUCCESS or not data or data[0]:
                        on.append(sid)
                if not on:
                    return True
            except Exception:
                pass
        return False

    def stop(self, hold: np.ndarray) -> None:
        """Hold ``hold`` (best effort), then torque off (confirmed by reading it back) unless the
        drive says keep holding. Never raises: the bus may be dead."""
        if self.ph is None:
            return
        try:
            self.send(self._seq, hold)
        except Exception:
            pass
        if self.torque_off_on_stop:
            self.torque_confirmed_off = self._torque_off()

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.closePort()
            except Exception:
                pass
            self.port = None
            self.ph = None

    def describe(self) -> dict:
        return {**super().describe(), "port": self.port_name, "baud": self.baud, "control": self.control,
                "servo_ids": list(self.ids), "drum_radius_m": self.radius, "models": dict(self.models),
                "answer_timeout_ms": 2 * self.latency_timer_ms + 2.0}
