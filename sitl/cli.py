"""The `companion-sitl` command line.

Subcommands are modules ``sitl.commands.<name>`` with ``configure(parser)`` and ``main(args) -> int``,
imported only when they run.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

COMMANDS: dict[str, str] = {
    "sea": "write a deck-motion log (camera-like observations) from the sea generator",
    "run": "run the simulated vehicle, sea and camera in real time",
    "bench": "measure real-time CPU share (camera on) and lockstep speed-up (camera off)",
    "replay-px4": "replay a PX4 SITL recording's velocity/yaw-rate setpoints through the stub and compare responses",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion-sitl", description="PX4-like SITL stub: vehicle, sea, deck, camera.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        module = f"sitl.commands.{name.replace('-', '_')}"
        if importlib.util.find_spec(module) is None:
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        importlib.import_module(module).configure(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).main(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
