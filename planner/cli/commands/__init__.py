"""One module per ``crp`` subcommand: a module here that defines ``register(subparsers, common)``
is the subcommand (found by :func:`planner.cli.main.command_modules`; nothing else to edit)."""
