"""`roverd config check [FILE]`: validate a configuration file."""

from __future__ import annotations

import argparse
import sys

from roverd.app.config import DEFAULT_CONFIG, load_config
from roverd.errors import ConfigError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `config`."""
    parser = sub.add_parser("config", help="check a configuration file")
    actions = parser.add_subparsers(dest="action", required=True)
    check = actions.add_parser("check", help="validate FILE (default: the shipped config.toml)")
    check.add_argument("file", nargs="?", default=str(DEFAULT_CONFIG))
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    """Print `ok` or each problem on its own line; exit 2 on error."""
    try:
        load_config(args.file)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return 2
    print("ok")
    return 0
