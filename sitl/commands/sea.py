"""`companion-sitl sea`: write camera-like deck observations of a generated sea as CSV."""

from __future__ import annotations

import argparse

from sitl.sea import SEAS, camera_observations, make_sea, write_deck_csv


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sea", choices=sorted(SEAS), default="paper-harsh", help="sea model (default paper-harsh)")
    parser.add_argument("--duration-s", type=float, default=180.0, help="length of the log in seconds (default 180)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--output", required=True, help="CSV file to write")


def main(args: argparse.Namespace) -> int:
    sea = make_sea(args.sea, args.seed)
    obs = camera_observations(sea, args.duration_s, seed=args.seed)
    write_deck_csv(args.output, obs, comment=f"companion-sitl sea --sea {args.sea} --seed {args.seed} --duration-s {args.duration_s}")
    print(f"wrote {len(obs.t_s)} observations ({int((~(obs.roll_rad == obs.roll_rad)).sum())} dropped) to {args.output}")
    return 0
