"""The `roverd` command line: one subcommand per module in roverd.app.subcommands."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from roverd.errors import RoverError

# Each module defines `add_parser(subparsers)`; the parser it adds sets `func(args) -> int`.
COMMAND_MODULES: tuple[str, ...] = (
    "roverd.app.subcommands.config_cmd",
    "roverd.app.subcommands.bench_cmd",
    "roverd.app.subcommands.token_cmd",
    "roverd.app.subcommands.ble_cmd",
    "roverd.app.subcommands.run_cmd",
    "roverd.app.subcommands.put_back_cmd",
    "roverd.app.subcommands.sim_cmd",
    "roverd.app.subcommands.experiment_cmd",
    "roverd.app.subcommands.firmware_cmd",
    "roverd.app.subcommands.doctor_cmd",
    "roverd.app.subcommands.install_cmd",
    "roverd.app.subcommands.calibrate_cmd",
    "roverd.app.subcommands.teaching_cmd",
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="roverd", description="A rover that learns to follow a road by evolving where to look."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `roverd` console script."""
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except RoverError as error:
        print(f"roverd: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
