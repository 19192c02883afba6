"""``crp keys``: make the role keys of a deployment (operator, executor, trajectory)."""

from __future__ import annotations

from planner.cli import Output

WHO_GETS_WHAT = (
    "copy to each machine only what its role needs:\n"
    "  robot PC (crp execute):    trajectory.key, operator.pub, executor.key\n"
    "  planner PC (crp serve):    trajectory.key, operator.pub\n"
    "  operator (client, crp plan --publish, commands): operator.key, executor.pub\n"
    "then point $CRP_KEYS_DIR (or --keys-dir) at that folder"
)


def register(sub, common) -> None:
    p = sub.add_parser("keys", parents=[common], help="make the role keys (operator, executor, trajectory)",
                       description="crp keys init DIR writes operator.key/.pub and executor.key/.pub (Ed25519) and "
                                   "trajectory.key (HMAC); private files 0600. See docs/service.md.")
    p.add_argument("action", choices=["init"], help="init: write a fresh key set")
    p.add_argument("directory", help="folder for the key files")
    p.add_argument("--force", action="store_true", help="replace existing key files")
    p.set_defaults(func=run)


def run(args) -> Output:
    from planner.auth import init_keys

    ids = init_keys(args.directory, force=args.force)
    text = (f"wrote {args.directory}: operator key {ids['operator']}, executor key {ids['executor']}, trajectory "
            f"key {ids['trajectory']}\n{WHO_GETS_WHAT}")
    return Output({"directory": args.directory, "key_ids": ids}, text)
