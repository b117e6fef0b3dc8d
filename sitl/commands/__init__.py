"""Subcommands of `companion-sitl`."""
