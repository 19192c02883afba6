"""``crp serve``: the zenoh planning service (queryable ``crp/@v1/<robot>/plan``)."""

from __future__ import annotations

import signal
import threading

from planner.cli import Output
from planner.service import config as zconfig


def register(sub, common) -> None:
    p = sub.add_parser("serve", parents=[common], help="serve plans over zenoh (crp/@v1/<robot>/plan)",
                       description="Answer plan queries on crp/@v1/<robot>/plan and publish accepted plans on "
                                   "crp/@v1/<robot>/trajectory. Runs until SIGINT/SIGTERM. See docs/service.md.")
    p.add_argument("--robot", nargs="+", action="extend", default=None, metavar="NAME",
                   help="robots to serve (built-in names or .toml paths); default seed001-tdcr")
    p.add_argument("--id", help="service id (default: random); named in replies and in its liveliness token")
    p.add_argument("--workers", type=int, default=1, help="planning worker processes (default 1)")
    p.add_argument("--time-limit", type=float, default=30.0, help="default per-request time limit in s (default 30)")
    p.add_argument("--max-time-limit", type=float, default=300.0, help="largest time_limit_s a request may ask for")
    p.add_argument("--max-payload", type=int, default=1 << 20, help="largest request payload in bytes (default 1 MiB)")
    p.add_argument("--key-file", help="HMAC key for signing published trajectories "
                                      "[$CRP_TRAJECTORY_KEY_FILE, $CRP_TRAJECTORY_KEY]")
    p.add_argument("--keys-dir", help="role keys (crp keys init): trajectory.key, operator.pub [$CRP_KEYS_DIR]")
    p.add_argument("--operator-pub", action="append", metavar="FILE",
                   help="public key of an operator whose signed requests may be published (repeatable) "
                        "[$CRP_KEYS_DIR/operator.pub]")
    p.add_argument("--max-reply", type=int, default=32 << 20,
                   help="largest reply in bytes (default 32 MiB); a request for more samples is refused (too_large)")
    zconfig.add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> Output:
    from planner.auth import keys_dir_file, load_credentials
    from planner.errors import RequestError
    from planner.security import load_key
    from planner.service.server import PlanService, ServiceConfig

    if args.workers < 1 or args.time_limit <= 0:
        raise RequestError("--workers must be >= 1 and --time-limit > 0")
    options = zconfig.from_args(args)
    if not options.listen and not options.connect:
        options.listen = ["tcp/127.0.0.1:7447"]
    cfg = ServiceConfig(robots=args.robot or ["seed001-tdcr"], workers=args.workers, time_limit_s=args.time_limit,
                        max_time_limit_s=max(args.max_time_limit, args.time_limit), max_payload_bytes=args.max_payload,
                        key=load_key(args.key_file or keys_dir_file(args.keys_dir, "trajectory.key")),
                        operators=load_credentials(keys_dir=args.keys_dir,
                                                   operator_pub=args.operator_pub).trusted_operators,
                        max_reply_bytes=args.max_reply, zenoh=options)
    if args.id:
        cfg.service_id = args.id
    service = PlanService(cfg)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        service.start()
        while not stop.wait(0.5):
            pass
    finally:
        stats = service.stats()
        service.close()
    counts = ", ".join(f"{k} {v}" for k, v in stats["counts"].items())
    return Output(stats, f"served {sum(stats['counts'].values())} queries ({counts})")
