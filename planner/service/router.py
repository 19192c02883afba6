"""A zenoh router in a Python session (no router binary can be installed here):
``python -m planner.service.router --listen tcp/127.0.0.1:7447``. Planning services and
executors connect to it; more services behind it = more planning capacity and fail-over."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from planner.service.config import ZenohOptions, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner.service.router", description=__doc__.split("\n")[0])
    p.add_argument("--listen", action="append", default=[], help="endpoint; repeatable (default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", default=[], help="another router; repeatable")
    args = p.parse_args(argv)
    options = ZenohOptions.from_env(mode="router", listen=args.listen or ["tcp/127.0.0.1:7447"], connect=args.connect)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(options)
    print(f"router ready on {options.listen}", file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
