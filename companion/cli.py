"""The `companion` command line.

Each subcommand is a module ``companion.commands.<name>`` (``-`` becomes ``_``) exposing
``configure(parser: argparse.ArgumentParser) -> None`` and ``main(args: argparse.Namespace) -> int``;
each benchmark is a module ``companion.bench.<name>`` with the same two functions.  Modules are imported
only when their command runs, so a broken optional stage cannot stop ``check-config``.

Exit codes: 0 success, 1 runtime failure, 2 bad input (config, file, arguments).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> one-line help.  Only commands whose module exists are offered.
COMMANDS: dict[str, str] = {
    "demo": "the README's main job: a simulated landing on the bundled SITL, with its report",
    "check-config": "validate a config file (exit 0, or 2 with every problem)",
    "config-defaults": "print the complete default config as YAML",
    "predict": "replay a deck-motion CSV causally and score the forecaster",
    "dry-run": "run the whole pipeline over a recorded video, commanding nothing",
    "run": "run the landing daemon (what systemd starts)",
    "sim": "start the SITL stub and the daemon together and report the landing",
    "report": "touchdown figures and plots of a recorded run",
    "identify": "fit the MPC's vehicle model (gain, time constant, dead time per axis) from a flight record",
}
BENCHES: dict[str, str] = {
    "forecast": "deck-motion forecaster accuracy and cost",
    "mpc": "MPC-NE solve time per 20 Hz tick and objective gap",
    "landing-numeric": "the paper's numerical landing experiment (MPC-NE vs standard MPC)",
    "vision": "tag detectors: accuracy, false positives, time per frame",
    "pipeline": "frame-to-setpoint latency and CPU share",
    "hover": "hover hold error over the pad in wind (MPC disturbance observer; mission held in WAIT)",
}


def _module_name(package: str, name: str) -> str:
    return f"{package}.{name.replace('-', '_')}"


def _available(package: str, table: dict[str, str]) -> dict[str, str]:
    return {n: h for n, h in table.items() if importlib.util.find_spec(_module_name(package, n)) is not None}


def build_parser() -> argparse.ArgumentParser:
    from companion import __version__

    parser = argparse.ArgumentParser(prog="companion", description="Deck-landing companion daemon (MPC-NE).")
    parser.add_argument("--version", action="version", version=f"companion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in _available("companion.commands", COMMANDS).items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=_module_name("companion.commands", name))
        importlib.import_module(_module_name("companion.commands", name)).configure(p)
    benches = _available("companion.bench", BENCHES)
    if benches:
        bench = sub.add_parser("bench", help="benchmarks that print figures", description="benchmarks that print figures")
        bsub = bench.add_subparsers(dest="bench", metavar="BENCH", required=True)
        for name, help_text in benches.items():
            p = bsub.add_parser(name, help=help_text, description=help_text)
            p.set_defaults(_module=_module_name("companion.bench", name))
            importlib.import_module(_module_name("companion.bench", name)).configure(p)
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
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
