"""The serial adapter: a line protocol to a microcontroller (Arduino-class boards as in seeds 001
and 004) over a serial port, with nothing but the standard library (termios).

Protocol ``crp-serial/1`` (ASCII, one message per line, ``\\n`` terminated, values SI in the
device's actuation unit, written with Python ``repr`` precision; full description in
docs/service.md)::

    host -> device                         device -> host
    HELLO crp-serial/1                     READY <n> <displacement|tension> [name ...]
    SET <seq> <v_1> ... <v_n>              FB <seq> <m_1> ... <m_n> [TIP <x> <y> <z>]
    STOP <v_1> ... <v_n>                   STOPPED        (hold these values, stop moving)
    GET                                    FB -1 <m_1> ... <m_n> [TIP <x> <y> <z>]   (state, no move)
    PING                                   PONG
                                           FAULT <text>   (any time: the device gave up)

Every SET is answered by exactly one FB with the same seq. The adapter waits ``timeout_s`` for
it; a missing, malformed or out-of-order answer, or a FAULT line, raises AdapterFault, and the
executor stops safely.
"""

from __future__ import annotations

import argparse
import os
import select
import termios
import time
import tty
from typing import Any

import numpy as np

from robots.adapters.base import Adapter, AdapterFault, Feedback

PROTOCOL = "crp-serial/1"
BAUDS = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400, 57600: termios.B57600,
         115200: termios.B115200, 230400: termios.B230400}
MAX_LINE = 4096


class LineLink:
    """Buffered line reading/writing on a raw file descriptor, with deadlines."""

    def __init__(self, fd: int, where: str) -> None:
        self.fd = fd
        self.where = where
        self._buf = b""

    def write_line(self, text: str) -> None:
        data = (text + "\n").encode("ascii")
        deadline = time.monotonic() + 1.0
        while data:
            try:
                n = os.write(self.fd, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                raise AdapterFault(f"{self.where}: write failed: {exc.strerror}") from None
            data = data[n:]
            if data:
                if time.monotonic() > deadline:
                    raise AdapterFault(f"{self.where}: write blocked for 1 s (device not reading)")
                select.select([], [self.fd], [], 0.01)

    def read_line(self, timeout_s: float) -> str | None:
        """The next line (without newline), or None when none is complete by the deadline."""
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([self.fd], [], [], remaining)
            if not ready:
                return None
            try:
                chunk = os.read(self.fd, 4096)
            except BlockingIOError:
                continue
            except OSError as exc:
                raise AdapterFault(f"{self.where}: read failed: {exc.strerror}") from None
            if not chunk:
                raise AdapterFault(f"{self.where}: link closed by the device")
            self._buf += chunk
            if len(self._buf) > MAX_LINE and b"\n" not in self._buf:
                raise AdapterFault(f"{self.where}: line longer than {MAX_LINE} bytes (wrong baud rate or protocol?)")
        line, _, self._buf = self._buf.partition(b"\n")
        try:
            return line.decode("ascii").strip()
        except UnicodeDecodeError:
            raise AdapterFault(f"{self.where}: non-ASCII bytes on the line (wrong baud rate?)") from None


def configure_raw(fd: int, baud: int) -> None:
    """8N1 raw mode at ``baud``: no echo, no line editing, no CR/LF translation."""
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    speed = BAUDS[baud]
    attrs[4] = attrs[5] = speed
    attrs[2] |= termios.CLOCAL | termios.CREAD
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def _floats(tokens: list[str], n: int, where: str, line: str) -> np.ndarray:
    if len(tokens) < n:
        raise AdapterFault(f"{where}: expected {n} values in {line!r}")
    try:
        values = np.array([float(v) for v in tokens[:n]])
    except ValueError:
        raise AdapterFault(f"{where}: non-numeric value in {line!r}") from None
    if not np.all(np.isfinite(values)):
        raise AdapterFault(f"{where}: non-finite value in {line!r}")
    return values


class SerialAdapter(Adapter):
    """Speaks ``crp-serial/1`` on ``port`` (e.g. /dev/ttyACM0, or a pseudo-terminal in tests)."""

    kind = "serial"
    spec = "serial:PORT"
    example = "serial:/dev/ttyACM0"

    @classmethod
    def add_arguments(cls, group: argparse._ArgumentGroup) -> None:
        group.add_argument("--serial-timeout", type=float, default=0.05,
                           help="serial: answer timeout in s (default 0.05; the dynamixel bus uses it too)")

    @classmethod
    def from_args(cls, arg: str, robot: Any, args: argparse.Namespace) -> "SerialAdapter":
        return cls(arg, robot, timeout_s=args.serial_timeout)

    def __init__(self, port: str, robot: Any = None, *, baud: int = 115200, timeout_s: float = 0.05,
                 actuation: str | None = None) -> None:
        if baud not in BAUDS:
            raise AdapterFault(f"serial: baud {baud} unsupported; allowed: {', '.join(map(str, BAUDS))}")
        self.port = port
        self.robot = robot
        self.baud = baud
        self.timeout_s = float(timeout_s)
        self.expected_actuation = actuation
        self.fd: int | None = None
        self.link: LineLink | None = None
        self._seq = -1
        self.n = 0

    def connect(self) -> Feedback:
        try:
            self.fd = os.open(self.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise AdapterFault(f"serial {self.port}: cannot open: {exc.strerror}") from None
        try:
            configure_raw(self.fd, self.baud)
        except termios.error as exc:
            raise AdapterFault(f"serial {self.port}: not a serial port ({exc})") from None
        self.link = LineLink(self.fd, f"serial {self.port}")
        self.link.write_line(f"HELLO {PROTOCOL}")
        line = self._expect("READY", max(self.timeout_s, 1.0))
        tokens = line.split()
        try:
            self.n = int(tokens[1])
            self.actuation = tokens[2]
        except (IndexError, ValueError):
            raise AdapterFault(f"serial {self.port}: malformed READY line {line!r}") from None
        self.names = tokens[3:3 + self.n] or [f"actuator_{i + 1}" for i in range(self.n)]
        if self.robot is not None and hasattr(self.robot, "tendon_names"):
            expected = self.robot.tendon_names()
            if self.n != len(expected):
                raise AdapterFault(f"serial {self.port}: device has {self.n} actuators, robot "
                                   f"'{self.robot.name}' has {len(expected)} tendons")
            if tokens[3:]:
                if list(self.names) != expected:
                    raise AdapterFault(f"serial {self.port}: device actuators {self.names} "
                                       f"differ from the robot's {expected}")
            self.names = expected
        if self.expected_actuation and self.actuation != self.expected_actuation:
            raise AdapterFault(f"serial {self.port}: device commands {self.actuation}, "
                               f"expected {self.expected_actuation}")
        self.link.write_line("PING")
        self._expect("PONG", max(self.timeout_s, 1.0))
        self.link.write_line("GET")
        line = self._expect("FB", max(self.timeout_s, 1.0))
        return self._parse_fb(line)

    def _expect(self, word: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            line = self.link.read_line(max(0.0, deadline - time.monotonic()))
            if line is None:
                raise AdapterFault(f"serial {self.port}: no {word} within {timeout_s * 1e3:.0f} ms "
                                   "(device not answering)")
            if line.startswith("FAULT"):
                raise AdapterFault(f"serial {self.port}: device fault: {line[5:].strip() or 'unspecified'}")
            if line.split(" ", 1)[0] == word:
                return line

    def _parse_fb(self, line: str) -> Feedback:
        tokens = line.split()
        where = f"serial {self.port}"
        try:
            seq = int(tokens[1])
        except (IndexError, ValueError):
            raise AdapterFault(f"{where}: malformed FB line {line!r}") from None
        values = _floats(tokens[2:], self.n, where, line)
        tip = None
        rest = tokens[2 + self.n:]
        if rest:
            if rest[0] != "TIP":
                raise AdapterFault(f"{where}: unexpected {rest[0]!r} in {line!r}")
            tip = _floats(rest[1:], 3, where, line)
        return Feedback(t=time.monotonic(), seq=seq, actuators=values, tip=tip)

    def send(self, seq: int, setpoint: np.ndarray) -> None:
        if self.link is None:
            raise AdapterFault(f"serial {self.port}: send before connect")
        values = np.asarray(setpoint, dtype=float).reshape(-1)
        if values.size != self.n or not np.all(np.isfinite(values)):
            raise AdapterFault(f"serial {self.port}: setpoint must be {self.n} finite values, got {values.tolist()}")
        self.link.write_line("SET " + str(int(seq)) + " " + " ".join(repr(float(v)) for v in values))
        self._seq = int(seq)

    def read(self) -> Feedback:
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            line = self.link.read_line(max(0.0, remaining))
            if line is None:
                raise AdapterFault(f"serial {self.port}: no FB for SET {self._seq} within "
                                   f"{self.timeout_s * 1e3:.0f} ms (device stopped answering)")
            if line.startswith("FAULT"):
                raise AdapterFault(f"serial {self.port}: device fault: {line[5:].strip() or 'unspecified'}")
            if not line.startswith("FB"):
                continue  # a late PONG/STOPPED: not for us
            fb = self._parse_fb(line)
            if fb.seq == self._seq:
                return fb
            if fb.seq > self._seq:
                raise AdapterFault(f"serial {self.port}: FB {fb.seq} answers a setpoint never sent "
                                   f"(last SET {self._seq})")
            # an older FB (answered late): skip it

    def stop(self, hold: np.ndarray) -> None:
        if self.link is None:
            return
        try:
            values = np.asarray(hold, dtype=float).reshape(-1)
            self.link.write_line("STOP " + " ".join(repr(float(v)) for v in values))
        except Exception:  # best effort: the link may be dead already
            pass

    def close(self) -> None:
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None
            self.link = None

    def describe(self) -> dict:
        return {**super().describe(), "port": self.port, "baud": self.baud, "timeout_s": self.timeout_s}
