"""A bus of Dynamixel X-series servos on a pseudo-terminal, speaking protocol 2.0: the Dynamixel
adapter's test partner and a bench stand-in (the adapter drives it through the real
``dynamixel-sdk``, unchanged).

What it implements, from the ROBOTIS protocol 2.0 e-manual:

* packets ``FF FF FD 00 | id | len_l len_h | instruction | params | crc_l crc_h``, byte stuffing
  (``FF FF FD`` in a payload is followed by an extra ``FD``), CRC-16 (polynomial 0x8005, the
  manual's table, computed here), status packets (instruction 0x55) with the error byte
  (bit 7 = hardware alert, low bits = result: 3 CRC error, 4 data range, 5 data length, 7 access);
* instructions PING, READ, WRITE, SYNC_READ (0x82: one status packet per listed id, in order),
  FAST_SYNC_READ (0x8A: one status packet holding every servo's error, id, data and CRC),
  SYNC_WRITE (0x83: no answer), REBOOT; a packet whose CRC fails is answered with error 3 when
  addressed to one servo, ignored when broadcast;
* the control-table addresses the adapter uses (XM430-W350): 0 model number, 6 firmware version,
  7 id, 11 operating mode (EEPROM: writable only with torque off, else access error), 64 torque
  enable, 70 hardware error status, 102 goal current, 116 goal position, 126 present current,
  128 present velocity, 132 present position;
* a servo that follows: in position mode the present position goes to the goal (``lag_steps`` > 0:
  a first-order lag per sync read); in current mode the present current is the goal and the
  position winds against a spring (``ticks_per_ma``). Torque off: current 0, no motion.

Faults: ``overload_after`` (after that many sync writes servo ``fault_id`` sets the overload bit
in Hardware Error Status, alerts in every status packet and turns its torque off, as the real one
does); ``silent_after`` (stops answering: a pulled cable). ``events`` records torque changes and
faults so tests can see the torque-off that followed a fault.

Run it alone (``python -m robots.adapters.dynamixel_emulator --ids 1,2,3,4 --link /tmp/dxl``): it
prints ``READY <pty path>`` and serves until killed.
"""

from __future__ import annotations

import argparse
import os
import select
import struct
import sys

from robots.adapters.fake_device import PtyDevice

HEADER = b"\xff\xff\xfd\x00"
PING, READ, WRITE, REBOOT, STATUS = 0x01, 0x02, 0x03, 0x08, 0x55
SYNC_READ, SYNC_WRITE, FAST_SYNC_READ = 0x82, 0x83, 0x8A
BROADCAST = 0xFE
ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_ACCESS, ALERT = 0x03, 0x04, 0x05, 0x07, 0x80
MODEL_XM430_W350, FIRMWARE = 1020, 48
ADDR = {"model": 0, "firmware": 6, "id": 7, "mode": 11, "torque": 64, "hw_error": 70, "goal_current": 102,
        "goal_position": 116, "present_current": 126, "present_velocity": 128, "present_position": 132}
EEPROM_END = 64
TABLE_SIZE = 147


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16 of protocol 2.0 (polynomial 0x8005, initial 0, MSB first)."""
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Byte stuffing: ``FF FF FD`` inside instruction+params is followed by an extra ``FD``."""
    return payload.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(payload: bytes) -> bytes:
    return payload.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    body = stuff(bytes([instruction]) + params)
    head = HEADER + bytes([servo_id]) + struct.pack("<H", len(body) + 2)
    data = head + body
    return data + struct.pack("<H", crc16(data))


class Servo:
    """One X-series servo's control table and motion."""

    def __init__(self, servo_id: int, position: int = 2048, ticks_per_ma: float = 0.5, lag_steps: float = 0.0) -> None:
        self.table = bytearray(TABLE_SIZE)
        self.ticks_per_ma = ticks_per_ma
        self.lag_steps = lag_steps
        self.put("model", MODEL_XM430_W350, 2)
        self.table[ADDR["firmware"]] = FIRMWARE
        self.table[ADDR["id"]] = servo_id
        self.table[ADDR["mode"]] = 3
        self.put("goal_position", position, 4, signed=True)
        self.put("present_position", position, 4, signed=True)
        self.spring_zero = position
        self._pos = float(position)

    @property
    def id(self) -> int:
        return self.table[ADDR["id"]]

    def get(self, name: str, size: int, signed: bool = False) -> int:
        a = ADDR[name]
        return int.from_bytes(self.table[a:a + size], "little", signed=signed)

    def put(self, name: str, value: int, size: int, signed: bool = False) -> None:
        a = ADDR[name]
        self.table[a:a + size] = int(value).to_bytes(size, "little", signed=signed)

    @property
    def torque(self) -> bool:
        return bool(self.table[ADDR["torque"]])

    def error_byte(self, result: int = 0) -> int:
        return result | (ALERT if self.table[ADDR["hw_error"]] else 0)

    def write(self, address: int, data: bytes) -> int:
        """Write to the control table; the status error (0 = ok)."""
        if address + len(data) > TABLE_SIZE or address < 0:
            return ERR_RANGE
        if address < EEPROM_END and self.torque:
            return ERR_ACCESS               # EEPROM is locked while torque is on
        if address <= ADDR["hw_error"] < address + len(data):
            return ERR_ACCESS               # read-only
        self.table[address:address + len(data)] = data
        if self.table[ADDR["hw_error"]] and self.torque:
            self.table[ADDR["torque"]] = 0  # a servo in error will not hold torque
        return 0

    def step(self) -> None:
        """Advance the motion by one exchange (called before each read of present values)."""
        if not self.torque:
            self.put("present_current", 0, 2, signed=True)
            self.put("present_velocity", 0, 4, signed=True)
            return
        mode = self.table[ADDR["mode"]]
        old = self._pos
        if mode == 0:   # current control: wind against a spring
            current = self.get("goal_current", 2, signed=True)
            self.put("present_current", current, 2, signed=True)
            target = self.spring_zero + current * 2.69 * self.ticks_per_ma
        else:           # position control
            target = float(self.get("goal_position", 4, signed=True))
            self.put("present_current", 0, 2, signed=True)
        k = 1.0 if self.lag_steps <= 0 else 1.0 / (1.0 + self.lag_steps)
        self._pos += k * (target - self._pos)
        self.put("present_position", int(round(self._pos)), 4, signed=True)
        self.put("present_velocity", int(round(self._pos - old)), 4, signed=True)


class DynamixelEmulator(PtyDevice):
    """Servos with ``ids`` on one pseudo-terminal bus; :meth:`start` serves on a thread."""

    thread_name = "dynamixel-emulator"

    def __init__(self, ids=(1, 2, 3, 4), *, positions: dict[int, int] | None = None, lag_steps: float = 0.0,
                 ticks_per_ma: float = 0.5, overload_after: int | None = None, fault_id: int | None = None,
                 silent_after: int | None = None, record: str | None = None) -> None:
        self.record = record
        self.servos = {i: Servo(i, (positions or {}).get(i, 2048), ticks_per_ma, lag_steps) for i in ids}
        self.overload_after = overload_after
        self.fault_id = fault_id if fault_id is not None else (list(ids)[0] if ids else None)
        self.silent_after = silent_after
        self.sync_writes = 0
        self.packets = 0
        self.crc_errors = 0
        self.events: list[tuple[str, int, int]] = []   # (what, id, value)
        self._buf = bytearray()
        super().__init__()

    # -- protocol ----------------------------------------------------------------------------
    def _status(self, servo: Servo, result: int = 0, params: bytes = b"") -> bytes:
        return packet(servo.id, STATUS, bytes([servo.error_byte(result)]) + params)

    def _event(self, what: str, servo_id: int, value: int) -> None:
        self.events.append((what, servo_id, value))
        if self.record:
            with open(self.record, "a") as handle:
                handle.write(f"{what}:{servo_id}:{value}\n")

    def _note_torque(self, servo: Servo, before: bool) -> None:
        if servo.torque != before:
            self._event("torque", servo.id, int(servo.torque))

    def handle(self, servo_id: int, instruction: int, params: bytes) -> bytes:
        """The bytes the bus answers to one instruction packet."""
        self.packets += 1
        if self.silent_after is not None and self.packets > self.silent_after:
            return b""
        targets = list(self.servos.values()) if servo_id == BROADCAST else (
            [self.servos[servo_id]] if servo_id in self.servos else [])
        if instruction == PING:
            return b"".join(self._status(s, 0, struct.pack("<HB", s.get("model", 2), FIRMWARE)) for s in targets)
        if instruction == READ:
            if servo_id == BROADCAST or not targets:
                return b""
            s = targets[0]
            if len(params) != 4:
                return self._status(s, ERR_LENGTH)
            address, length = struct.unpack("<HH", params)
            if address + length > TABLE_SIZE:
                return self._status(s, ERR_RANGE)
            s.step()
            return self._status(s, 0, bytes(s.table[address:address + length]))
        if instruction == WRITE:
            if len(params) < 3:
                return b"" if servo_id == BROADCAST else b"".join(self._status(s, ERR_LENGTH) for s in targets)
            address = struct.unpack("<H", params[:2])[0]
            out = b""
            for s in targets:
                before = s.torque
                err = s.write(address, params[2:])
                self._note_torque(s, before)
                if servo_id != BROADCAST:
                    out += self._status(s, err)
            return out
        if instruction == SYNC_WRITE:
            address, length = struct.unpack("<HH", params[:4])
            body = params[4:]
            if length <= 0 or len(body) % (length + 1):
                return b""
            self.sync_writes += 1
            for k in range(0, len(body), length + 1):
                s = self.servos.get(body[k])
                if s is None:
                    continue
                before = s.torque
                s.write(address, body[k + 1:k + 1 + length])
                self._note_torque(s, before)
            self._maybe_fault()
            return b""
        if instruction == SYNC_READ:
            address, length = struct.unpack("<HH", params[:4])
            out = b""
            for sid in params[4:]:
                s = self.servos.get(sid)
                if s is None:
                    continue
                s.step()
                out += self._status(s, 0, bytes(s.table[address:address + length]))
            return out
        if instruction == FAST_SYNC_READ:
            # one status packet for all: [error, id, data, crc] per servo, the last crc being the packet's
            address, length = struct.unpack("<HH", params[:4])
            listed = [self.servos[sid] for sid in params[4:] if sid in self.servos]
            if not listed:
                return b""
            size = 1 + (length + 4) * len(listed)
            data = bytearray(HEADER + bytes([BROADCAST]) + struct.pack("<H", size) + bytes([STATUS]))
            for k, s in enumerate(listed):
                s.step()
                data += bytes([s.error_byte(), s.id]) + bytes(s.table[address:address + length])
                if k < len(listed) - 1:
                    data += struct.pack("<H", crc16(bytes(data)))
            return bytes(data) + struct.pack("<H", crc16(bytes(data)))
        if instruction == REBOOT:
            out = b""
            for s in targets:
                s.table[ADDR["hw_error"]] = 0
                before = s.torque
                s.table[ADDR["torque"]] = 0
                self._note_torque(s, before)
                out += self._status(s) if servo_id != BROADCAST else b""
            return out
        return b"".join(self._status(s, 0x02) for s in targets)    # instruction error

    def _maybe_fault(self) -> None:
        if self.overload_after is not None and self.sync_writes > self.overload_after:
            s = self.servos.get(self.fault_id)
            if s is not None and not s.table[ADDR["hw_error"]]:
                s.table[ADDR["hw_error"]] = 0x20      # overload
                s.table[ADDR["torque"]] = 0
                self._event("overload", s.id, 0x20)

    def feed(self, data: bytes) -> bytes:
        """Consume received bytes; return everything to answer (whole packets only)."""
        self._buf += data
        out = b""
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                del self._buf[:max(0, len(self._buf) - 3)]
                return out
            del self._buf[:start]
            if len(self._buf) < 7:
                return out
            length = struct.unpack("<H", self._buf[5:7])[0]
            total = 7 + length
            if length < 3 or length > 1024:
                del self._buf[:1]
                continue
            if len(self._buf) < total:
                return out
            raw = bytes(self._buf[:total])
            del self._buf[:total]
            servo_id = raw[4]
            if crc16(raw[:-2]) != struct.unpack("<H", raw[-2:])[0]:
                self.crc_errors += 1
                if servo_id in self.servos:
                    out += self._status(self.servos[servo_id], ERR_CRC)
                continue
            body = unstuff(raw[7:-2])
            out += self.handle(servo_id, body[0], body[1:])

    # -- serving -----------------------------------------------------------------------------
    def serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self.master, 4096)
            except OSError:
                return
            if not data:
                return
            answer = self.feed(data)
            if answer:
                try:
                    os.write(self.master, answer)
                except OSError:
                    return



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robots.adapters.dynamixel_emulator", description=__doc__.split("\n")[0])
    p.add_argument("--ids", default="1,2,3,4", help="comma-separated servo ids")
    p.add_argument("--lag-steps", type=float, default=0.0)
    p.add_argument("--overload-after", type=int, help="servo --fault-id overloads after this many sync writes")
    p.add_argument("--fault-id", type=int)
    p.add_argument("--silent-after", type=int, help="stop answering after this many packets")
    p.add_argument("--link", help="also make this symlink to the pseudo-terminal")
    p.add_argument("--record", help="append every torque change and fault to this file (what:id:value lines)")
    args = p.parse_args(argv)
    emu = DynamixelEmulator([int(i) for i in args.ids.split(",") if i], lag_steps=args.lag_steps,
                            overload_after=args.overload_after, fault_id=args.fault_id, silent_after=args.silent_after,
                            record=args.record)
    return emu.run_foreground(args.link)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
