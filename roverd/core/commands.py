"""The three drive commands of the thesis robot, in the net's output order."""

from __future__ import annotations

from enum import IntEnum


class Command(IntEnum):
    """A drive command; the value is the index of the net output that votes for it."""

    FORWARD = 0
    LEFT = 1
    RIGHT = 2

    @property
    def letter(self) -> str:
        """The one-letter name used on the remote channel (F, L, R)."""
        return self.name[0]

    @classmethod
    def from_letter(cls, letter: str) -> Command:
        """The command for `F`, `L` or `R` (case-insensitive)."""
        for command in cls:
            if command.letter == letter.upper():
                return command
        from roverd.errors import InputError

        raise InputError(f"unknown drive command {letter!r}: use F, L or R")


COMMANDS: tuple[Command, ...] = (Command.FORWARD, Command.LEFT, Command.RIGHT)
