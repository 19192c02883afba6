"""``crp execute``: the executor daemon for the robot PC (plays signed trajectories safely)."""

from __future__ import annotations

import signal
import sys
import threading

from planner.cli import Output
from planner.service import config as zconfig
from robots.adapters import adapter_classes


def register(sub, common) -> None:
    p = sub.add_parser("execute", parents=[common], help="run the executor daemon (robot PC)",
                       description="Subscribe to crp/@v1/<robot>/trajectory, validate every trajectory against this "
                                   "robot's own limits, play it through the adapter and log everything. Runs until "
                                   "SIGINT/SIGTERM. See docs/service.md.")
    p.add_argument("--robot", default="seed001-tdcr", help="robot description (built-in name or .toml path)")
    adapters = adapter_classes()
    p.add_argument("--adapter", default="sim", help=f"{' | '.join(cls.spec for cls in adapters.values())} "
                   "(default sim); each adapter's own options are listed under its name")
    p.add_argument("--id", help="executor id (default: random); part of the key expressions")
    p.add_argument("--log", default="executor.log", help="append-only log file (default ./executor.log)")
    p.add_argument("--rate", type=float, default=500.0, help="control rate in Hz (default 500)")
    p.add_argument("--state-every", type=int, default=1, help="publish state every N control ticks (default 1)")
    p.add_argument("--sync-interval", type=float, default=0.1, help="log fsync interval in s (default 0.1)")
    p.add_argument("--max-age", type=float, default=300.0,
                   help="refuse trajectories issued longer ago, s (default 300)")
    p.add_argument("--max-late", type=float, default=0.05,
                   help="fault when a control tick is this late while moving, s (default 0.05)")
    p.add_argument("--key-file", help="HMAC key that trajectories must be signed with "
                                      "[$CRP_TRAJECTORY_KEY_FILE, $CRP_TRAJECTORY_KEY]")
    p.add_argument("--keys-dir", help="role keys (crp keys init): trajectory.key, operator.pub, executor.key "
                                      "[$CRP_KEYS_DIR]")
    p.add_argument("--operator-pub", action="append", metavar="FILE",
                   help="operator public key whose signed commands this executor obeys (repeatable) "
                        "[$CRP_KEYS_DIR/operator.pub]")
    p.add_argument("--executor-key", help="this executor's private key, signs its state messages "
                                          "[$CRP_KEYS_DIR/executor.key]")
    p.add_argument("--anonymous-estop", action="store_true",
                   help="also obey an unsigned e-stop (anyone on the network may then stop the robot; off by default)")
    p.add_argument("--heartbeat-timeout", type=float, default=0.0,
                   help="safe hold when no signed operator heartbeat arrives for this long while moving, s "
                        "(default 0: off; link loss to the router is always a safe hold)")
    p.add_argument("--max-trajectory-bytes", type=int, default=8 << 20,
                   help="largest trajectory payload taken, bytes (default 8 MiB; checked before any parsing)")
    p.add_argument("--idle-rate", type=float, default=25.0,
                   help="control rate while holding (not moving), Hz (default 25; commands are taken at once)")
    p.add_argument("--rt-priority", type=int, default=50,
                   help="SCHED_FIFO priority of the control thread when permitted (root/CAP_SYS_NICE), 0 = normal "
                        "priority (default 50; refused quietly without the right, noted in the log)")
    p.add_argument("--closed-loop", action="store_true", help="correct setpoints from the measured tip (QP fast path)")
    zconfig.add_arguments(p)
    for cls in adapters.values():
        cls.add_arguments(p.add_argument_group(f"--adapter {cls.spec}", cls.add_arguments.__doc__))
    p.set_defaults(func=run)


def run(args) -> Output:
    from planner.auth import keys_dir_file, load_credentials
    from planner.errors import RequestError
    from planner.executor.core import Executor, ExecutorConfig
    from planner.executor.node import ExecutorNode
    from planner.security import load_key
    from robots.adapters import AdapterFault, adapter_from_args
    from robots.description import load_robot

    robot = load_robot(args.robot)
    creds = load_credentials(keys_dir=args.keys_dir, executor_key=args.executor_key, operator_pub=args.operator_pub)
    key = load_key(args.key_file or (keys_dir_file(args.keys_dir, "trajectory.key")))
    if key is None:
        raise RequestError("no trajectory key: set $CRP_TRAJECTORY_KEY (or $CRP_TRAJECTORY_KEY_FILE, --key-file, "
                           "--keys-dir); the executor only plays signed trajectories")
    if not creds.trusted_operators:
        raise RequestError("no operator public key: give --operator-pub FILE or --keys-dir (crp keys init makes one); "
                           "the executor only obeys commands signed by its operator")
    if creds.executor is None:
        raise RequestError("no executor key: give --executor-key FILE or --keys-dir; the executor signs its state "
                           "messages so that clients can tell them from forged ones")
    options = zconfig.from_args(args)
    adapter = adapter_from_args(args.adapter, robot, args)
    try:
        config = ExecutorConfig(executor_id=args.id, rate_hz=args.rate, idle_rate_hz=args.idle_rate,
                                state_every=args.state_every, sync_interval_s=args.sync_interval,
                                max_age_s=args.max_age, max_late_s=args.max_late, closed_loop=args.closed_loop,
                                rt_priority=args.rt_priority or None, anonymous_estop=args.anonymous_estop,
                                heartbeat_timeout_s=args.heartbeat_timeout)
        executor = Executor(robot, adapter, log_path=args.log, key=key, config=config,
                            operators=creds.trusted_operators)
    except AdapterFault as exc:
        raise RequestError(f"adapter {args.adapter}: {exc}") from None
    node = ExecutorNode(executor, options, signer=creds.executor, max_trajectory_bytes=args.max_trajectory_bytes)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node.start()
    print(f"crp execute: ready: executor {executor.id} for {robot.name} on {args.adapter} at {args.rate:g} Hz, "
          f"log {args.log}{' (recovered after an unclean shutdown)' if executor.recovered else ''}; obeys operator "
          f"keys {', '.join(creds.trusted_operators.describe())}; signs state with {creds.executor.key_id}",
          file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        node.close()
    data = {"executor": executor.id, "robot": robot.name, "mode": executor.mode, "fault": executor.fault,
            "completed": executor.completed, "log": str(executor.log.path)}
    return Output(data, f"executor {executor.id} stopped in mode {executor.mode}; "
                        f"{len(executor.completed)} trajectories played; log {args.log}")
