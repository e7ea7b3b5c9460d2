"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def whole_number(minimum: int, what: str = "value") -> Callable[[str], int]:
    """An argparse type: a whole number of at least `minimum`, with a message naming `what`."""

    def parse(value: str) -> int:
        try:
            number = int(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} {value!r} is not a whole number") from None
        if number < minimum:
            raise argparse.ArgumentTypeError(f"{what} {value} must be at least {minimum}")
        return number

    return parse
