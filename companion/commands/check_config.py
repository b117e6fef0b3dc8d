"""`companion check-config FILE`: exit 0 if the file is valid, else 2 with every problem on stderr."""

from __future__ import annotations

import argparse
import sys

from companion.config import ConfigError, load_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="YAML config file")


def main(args: argparse.Namespace) -> int:
    try:
        load_config(args.file)
    except ConfigError as exc:
        print(exc.report(args.file), file=sys.stderr)
        return 2
    print(f"{args.file}: ok")
    return 0
