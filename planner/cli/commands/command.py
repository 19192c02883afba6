"""``crp command``: the operator's console for an executor: signed start / pause / resume / stop /
e-stop / reset / status, the list of executors alive, and ``--follow`` (progress until the
trajectory ends, with heartbeats for ``--heartbeat-timeout``)."""

from __future__ import annotations

import sys
import time

from planner.cli import Output

ACTIONS = ("list", "status", "start", "pause", "resume", "stop", "e-stop", "reset", "heartbeat")


def register(sub, common) -> None:
    p = sub.add_parser("command", parents=[common], help="send a signed command to an executor (operator console)",
                       description="Commands are signed with the operator's key ($CRP_KEYS_DIR/operator.key or "
                                   "--keys-dir); state messages are checked against the executor's public key. "
                                   "See docs/service.md.")
    p.add_argument("action", choices=ACTIONS, help="list: executors alive; the others go to --executor")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="router or executor endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--robot", default="seed001-tdcr", help="robot name (default seed001-tdcr)")
    p.add_argument("--executor", help="executor id (default: the one alive for the robot)")
    p.add_argument("--keys-dir", help="operator.key and executor.pub [$CRP_KEYS_DIR]")
    p.add_argument("--follow", action="store_true",
                   help="after the command, print progress until the trajectory ends (sending heartbeats)")
    p.add_argument("--timeout", type=float, default=5.0, help="answer timeout in s (default 5)")
    p.set_defaults(func=run)


def _pick_executor(client, robot: str, wanted: str | None) -> str:
    from planner.errors import PlanningError

    if wanted:
        return wanted
    alive = client.executors(robot)
    if len(alive) != 1:
        raise PlanningError(f"--executor: {len(alive)} executors of {robot} are alive ({', '.join(alive) or 'none'}); "
                            "name one", code="invalid_request")
    return alive[0]


def run(args) -> Output:
    from planner.auth import load_credentials
    from planner.client import PlanClient, StateWatcher
    from planner.errors import PlanningError
    from planner.service.config import ZenohOptions

    creds = load_credentials(keys_dir=args.keys_dir)
    with PlanClient(options=ZenohOptions.from_env(connect=list(args.connect)), timeout_s=args.timeout,
                    credentials=creds) as client:
        if args.action == "list":
            alive = client.executors(args.robot)
            return Output({"robot": args.robot, "executors": alive},
                          "\n".join(alive) if alive else f"no executor of {args.robot} is alive")
        if args.action not in ("status",) and creds.operator is None:
            raise PlanningError("no operator key: set $CRP_KEYS_DIR or --keys-dir (operator.key); executors obey "
                                "only signed commands", code="unauthorized")
        executor = _pick_executor(client, args.robot, args.executor)
        watch = StateWatcher(client, args.robot, executor) if args.follow else None
        answer = client.command(args.robot, executor, args.action, timeout_s=args.timeout)
        data = {"robot": args.robot, "executor": executor, "answer": answer}
        state = answer.get("state") or {}
        text = (f"{executor}: {args.action}: {'ok' if answer.get('ok') else 'refused'} (mode {answer.get('mode')})"
                + (f": {answer.get('message')}" if answer.get("message") else "")
                + (f"\n  mode {state.get('mode')}, trajectory {(state.get('trajectory') or {}).get('id')}, "
                   f"progress {state.get('progress')}, fault {state.get('fault')}" if state else ""))
        if watch is not None and answer.get("ok"):
            data["final"] = _follow(client, watch, args.robot, executor)
            text += f"\n  ended: {data['final'].get('event') or data['final'].get('mode')}"
        if watch is not None:
            watch.close()
        return Output(data, text, exit_code=0 if answer.get("ok") else 2)


def _endings(watch) -> list[str]:
    events = [m["event"]["type"] for m in list(watch.messages) if m.get("event")]
    return [e for e in events if e in ("completed", "stopped", "fault")]


def _follow(client, watch, robot: str, executor: str, give_up_s: float = 3600.0) -> dict:
    """Progress to stderr until the executor stops moving (completed, stopped or fault); sends
    heartbeats meanwhile."""
    stop_beats = client.keep_alive(robot, executor, 0.2)
    last_print, seen_moving = 0.0, False
    deadline = time.monotonic() + give_up_s
    try:
        while time.monotonic() < deadline:
            time.sleep(0.05)
            msg = watch.last
            if not msg:
                continue
            moving = msg.get("mode") in ("running", "pausing", "paused", "resuming", "stopping")
            seen_moving = seen_moving or moving
            if seen_moving and not moving:
                # the executor announces the mode change first and the ending (completed, stopped,
                # fault) in the next message: give that one a moment to arrive on a loaded host
                ends = _endings(watch)
                grace = time.monotonic() + 2.0
                while not ends and time.monotonic() < grace:
                    time.sleep(0.05)
                    ends = _endings(watch)
                msg = watch.last
                return {"mode": msg.get("mode"), "event": ends[-1] if ends else None,
                        "fault": msg.get("fault"), "tracking": msg.get("tracking"), "tau": msg.get("tau")}
            if moving and time.monotonic() - last_print > 0.5:
                last_print = time.monotonic()
                print(f"crp command: {executor} {msg.get('mode')} {100 * (msg.get('progress') or 0):5.1f} %",
                      file=sys.stderr, flush=True)
        return {"mode": watch.last.get("mode") if watch.last else None, "event": "gave up waiting"}
    finally:
        stop_beats()
