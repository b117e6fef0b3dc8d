"""`companion config-defaults`: print the complete default config as YAML (the source of config/companion.yaml)."""

from __future__ import annotations

import argparse

import yaml

from companion.config import CompanionConfig, to_plain

HEADER = """\
# Deck-landing companion: every setting with its default value.
# Units are in the key names; angles in radians unless a key ends in _deg. World frame: PX4 local NED.
# A site file needs only `version` and what it changes. Check one with: companion check-config FILE
# Regenerate this file with: companion config-defaults > config/companion.yaml
"""


def configure(parser: argparse.ArgumentParser) -> None:
    pass


def main(args: argparse.Namespace) -> int:
    print(HEADER + yaml.safe_dump(to_plain(CompanionConfig()), sort_keys=False, default_flow_style=False), end="")
    return 0
