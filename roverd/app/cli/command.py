"""The `roverd` command line: one subcommand per module in roverd.app.cli."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from roverd.errors import RoverError
from roverd.workers import pin_threads

# Each module defines `add_parser(subparsers)`; the parser it adds sets `func(args) -> int`.
COMMAND_MODULES: tuple[str, ...] = (
    "roverd.app.cli.config_cmd",
    "roverd.app.cli.bench_cmd",
    "roverd.app.cli.token_cmd",
    "roverd.app.cli.ble_cmd",
    "roverd.app.cli.run_cmd",
    "roverd.app.cli.put_back_cmd",
    "roverd.app.cli.sim_cmd",
    "roverd.app.cli.experiment_cmd",
    "roverd.app.cli.firmware_cmd",
    "roverd.app.cli.doctor_cmd",
    "roverd.app.cli.install_cmd",
    "roverd.app.cli.calibrate_cmd",
    "roverd.app.cli.teaching_cmd",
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
    # One BLAS and one OpenCV thread, as in the pool's workers: this process's matrices are
    # small (a decision's 32 x 960 by 960 x 30), and OpenBLAS's thread per core made that one
    # product take 12.7 ms instead of 0.08 ms on a 2-core machine whose other core was busy.
    pin_threads()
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
