"""A planning service that also answers on its own key ``crp/@v1/<robot>/plan/<service id>``:
the real :class:`planner.service.server.PlanService` plus the one queryable declaration that
per-service addressing needs (planner/remote_batch.py; not yet in ``crp serve``). Test helper:
``python tests/addressable_service.py --connect ENDPOINT``; prints ``addressable: <id>`` on stderr and
serves until SIGTERM."""

import argparse
import signal
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.remote_batch import service_plan_key  # noqa: E402
from planner.service.config import ZenohOptions  # noqa: E402
from planner.service.server import PlanService, ServiceConfig  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", action="append", required=True)
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args()
    service = PlanService(ServiceConfig(robots=["seed001-tdcr"], workers=args.workers,
                                        zenoh=ZenohOptions(mode="client", connect=args.connect))).start()
    own = service.session.declare_queryable(service_plan_key("seed001-tdcr", service.config.service_id),
                                            lambda q: service._on_query(q, "seed001-tdcr"))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"addressable: {service.config.service_id}", file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        own.undeclare()
        service.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
