"""Entry point of ``crp``: builds the parser from the command modules, runs one, prints its
result (one JSON object on stdout under ``--json``), and turns user errors into one clear line
on stderr with a non-zero exit code (``--debug`` shows the traceback)."""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from types import ModuleType

from planner.cli import Output
from planner.errors import PlanningError
from robots.errors import DescriptionError, ModelInputError
from robots.plugins import constant, discover
from solvers.errors import SolverError

USER_ERRORS = (PlanningError, DescriptionError, ModelInputError, SolverError, FileNotFoundError)


def _common_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    common.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    return common


def command_modules() -> dict[str, ModuleType]:
    """The modules of :mod:`planner.cli.commands` that declare ``register(subparsers, common)``,
    by module name (the subcommand each adds)."""
    return discover("planner.cli.commands",
                    constant("register", key=lambda module, _: module.__name__.rpartition(".")[2]))


def build_parser() -> argparse.ArgumentParser:
    common = _common_parser()
    parser = argparse.ArgumentParser(
        prog="crp", parents=[common],
        description="Continuum-robot planning: plan, serve, execute, diagnose, simulate.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in command_modules().values():
        module.register(sub, common)
    return parser


def _error_code(exc: BaseException) -> str:
    if isinstance(exc, PlanningError):
        return exc.code
    if isinstance(exc, (DescriptionError, ModelInputError, FileNotFoundError)):
        return "invalid_request"
    return "solver_failed"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        out: Output = args.func(args)
    except USER_ERRORS as exc:
        if getattr(args, "debug", False):
            traceback.print_exc()
        message = str(exc) if not isinstance(exc, FileNotFoundError) else f"{exc.filename}: no such file"
        print(f"crp {args.command}: error: {message}", file=sys.stderr)
        if getattr(args, "json", False):
            details = getattr(exc, "details", {})
            print(json.dumps({"error": {"code": _error_code(exc), "message": message, "details": details}}))
        return 2
    except KeyboardInterrupt:
        print(f"crp {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an internal bug: still one line unless --debug
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"crp {args.command}: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps({"error": {"code": "internal", "message": f"{type(exc).__name__}: {exc}"}}))
        return 1
    if getattr(args, "json", False):
        print(json.dumps(out.data, allow_nan=False))
    elif out.text:
        print(out.text)
    return out.exit_code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
