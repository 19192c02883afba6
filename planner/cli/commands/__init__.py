"""One module per ``crp`` subcommand."""
