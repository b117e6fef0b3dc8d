"""`companion demo`: the README's main job — ``companion sim --scenario paper-harsh`` ending with the landing report.

Starts the SITL stub (PX4-like vehicle over MAVLink, the paper's harsh sea, wind, the camera stream) and the real
daemon process against it on loopback, lets the daemon take off, find the pad, collect deck motion until the
forecast is ready and land with MPC-NE's J2 on, then prints the landing report (deck tilt, sink speed and offset
at touchdown, time since the forecast was ready, time per phase) and writes the plots into the run directory.
Options are those of ``companion sim``; ``--quick`` instead replays a generated paper-harsh deck log through
``companion predict`` (no flight: the forecaster alone, a few seconds).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from companion.commands import sim


def configure(parser: argparse.ArgumentParser) -> None:
    sim.configure(parser)
    parser.add_argument("--quick", action="store_true",
                        help="no flight: generate a paper-harsh deck log (sitl.sea) and run `companion predict` on it")


def _quick(args: argparse.Namespace) -> int:
    import importlib.util

    from sitl.sea import camera_observations, make_sea, write_deck_csv

    if importlib.util.find_spec("companion.commands.predict") is None:
        print("companion demo --quick: `companion predict` is not available in this build")
        return 1
    from companion.cli import main as cli_main

    path = Path(tempfile.mkdtemp(prefix="demo-")) / "paper-harsh-deck.csv"
    obs = camera_observations(make_sea("paper-harsh", args.seed or 0), 180.0, seed=args.seed or 0)
    write_deck_csv(str(path), obs, comment="companion demo --quick: paper-harsh deck, 180 s, camera-like observations")
    print(f"companion demo --quick: wrote {len(obs.t_s)} deck observations to {path}; running companion predict")
    return cli_main(["predict", "--input", str(path)])


def main(args: argparse.Namespace) -> int:
    if getattr(args, "quick", False):
        return _quick(args)
    if args.scenario is None:
        args.scenario = "paper-harsh"
    return sim.main(args)
