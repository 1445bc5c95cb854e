"""Subcommands of the `atlascar2` console script, one module each (see `daemon.cli.COMMANDS`)."""
