"""A fake microcontroller on a pseudo-terminal that speaks ``crp-serial/1`` (see
robots/adapters/serial.py): the serial adapter's test partner and a bench stand-in.

The device follows each SET with a first-order lag (``lag_steps``: 0 = exact) and answers FB;
``silent_after`` makes it stop answering after that many SETs (a hung board or a pulled cable),
``fault_after`` makes it send ``FAULT`` instead. It records what it received (``received``; and
appends each line to ``record`` when given) so tests can see the STOP that held the robot.

Run it alone (``python -m robots.adapters.fake_device --n 4 --link /tmp/tty``): it prints
``READY <slave path>`` on stdout and serves until killed.
"""

from __future__ import annotations

import argparse
import os
import pty
import sys
import threading
import tty

import numpy as np

from robots.adapters.serial import PROTOCOL, LineLink


class PtyDevice:
    """An emulated device on a pseudo-terminal: the slave end is what an adapter opens
    (:attr:`path`); :meth:`serve` (the subclass's) answers on the master end, on a thread."""

    thread_name = "pty-device"

    def __init__(self) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)  # the slave keeps raw settings until the adapter opens it
        self.path = os.ttyname(self.slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def serve(self) -> None:
        raise NotImplementedError

    def start(self) -> str:
        self._thread = threading.Thread(target=self.serve, name=self.thread_name, daemon=True)
        self._thread.start()
        return self.path

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def run_foreground(self, link: str | None = None) -> int:
        """Serve in this thread until interrupted (the ``python -m`` entry points): optionally a
        symlink ``link`` to the pseudo-terminal, ``READY <path>`` on stdout first."""
        if link:
            if os.path.lexists(link):
                os.unlink(link)
            os.symlink(self.path, link)
        print(f"READY {self.path}", flush=True)
        try:
            self.serve()
        except KeyboardInterrupt:
            pass
        finally:
            self.close()
        return 0


class FakeDevice(PtyDevice):
    thread_name = "fake-device"

    def __init__(self, n: int = 4, actuation: str = "displacement", names: list[str] | None = None, *,
                 initial=None, lag_steps: float = 0.0, silent_after: int | None = None,
                 fault_after: int | None = None, record: str | None = None) -> None:
        self.n = n
        self.actuation = actuation
        self.names = names or []
        self.state = np.zeros(n) if initial is None else np.asarray(initial, dtype=float).copy()
        self.lag_steps = float(lag_steps)
        self.silent_after = silent_after
        self.fault_after = fault_after
        self.record = record
        self.received: list[str] = []
        self.sets = 0
        self.held: np.ndarray | None = None
        super().__init__()

    def _log(self, line: str) -> None:
        self.received.append(line)
        if self.record:
            with open(self.record, "a") as handle:
                handle.write(line + "\n")

    def _fb(self, seq: int) -> str:
        return f"FB {seq} " + " ".join(repr(float(v)) for v in self.state)

    def handle(self, line: str) -> str | None:
        """The answer to one host line (None: no answer)."""
        self._log(line)
        tokens = line.split()
        if not tokens:
            return None
        word = tokens[0]
        if word == "HELLO":
            if tokens[1:2] != [PROTOCOL]:
                return f"FAULT protocol {tokens[1:2]} unsupported, speaking {PROTOCOL}"
            return f"READY {self.n} {self.actuation} " + " ".join(self.names)
        if word == "PING":
            return "PONG"
        if word == "GET":
            return self._fb(-1)
        if word == "SET":
            self.sets += 1
            if self.silent_after is not None and self.sets > self.silent_after:
                return None
            if self.fault_after is not None and self.sets > self.fault_after:
                return "FAULT motor driver overcurrent"
            target = np.array([float(v) for v in tokens[2:2 + self.n]])
            k = 1.0 if self.lag_steps <= 0 else 1.0 / (1.0 + self.lag_steps)
            self.state = self.state + k * (target - self.state)
            return self._fb(int(tokens[1]))
        if word == "STOP":
            self.held = np.array([float(v) for v in tokens[1:1 + self.n]])
            self.state = self.held.copy()
            return "STOPPED"
        return f"FAULT unknown command {word!r}"

    def serve(self) -> None:
        link = LineLink(self.master, "fake device")
        while not self._stop.is_set():
            try:
                line = link.read_line(0.05)
            except Exception:
                return
            if line is None:
                continue
            answer = self.handle(line)
            if answer is not None:
                try:
                    link.write_line(answer)
                except Exception:
                    return



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robots.adapters.fake_device", description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=4)
    p.add_argument("--actuation", default="displacement", choices=("displacement", "tension"))
    p.add_argument("--names", default="", help="comma-separated actuator names")
    p.add_argument("--initial", default="", help="comma-separated initial values")
    p.add_argument("--silent-after", type=int)
    p.add_argument("--fault-after", type=int)
    p.add_argument("--lag-steps", type=float, default=0.0)
    p.add_argument("--record", help="append every received line to this file")
    p.add_argument("--link", help="also make this symlink to the pseudo-terminal")
    args = p.parse_args(argv)
    initial = [float(v) for v in args.initial.split(",")] if args.initial else None
    dev = FakeDevice(args.n, args.actuation, [n for n in args.names.split(",") if n], initial=initial,
                     lag_steps=args.lag_steps, silent_after=args.silent_after, fault_after=args.fault_after,
                     record=args.record)
    return dev.run_foreground(args.link)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
