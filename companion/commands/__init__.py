"""Subcommands of the `companion` CLI, one module each (see companion.cli)."""
