"""Test helpers for the simulated motor board: the host end of its pty, byte times."""

from __future__ import annotations

import os
import termios
import tty

# One byte at 115200 baud, 8N1: 10 bits.
BYTE_S = 10 / 115200
# simavr's receive time per byte at UBRR 16, U2X (it counts a parity bit: 11 bits of 136 cycles)
SIM_BYTE_S = 11 * 136 / 16e6


class BoardPort:
    """The host end of the simulated board's pty, raw, for writing protocol bytes."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd, termios.TCSANOW)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self.fd, view)
            view = view[written:]

    def drain_input(self) -> bytes:
        """Read (and discard) what the board sent, so the pty never fills."""
        chunks = []
        while True:
            try:
                chunk = os.read(self.fd, 4096)
            except BlockingIOError:
                break
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)

    def close(self) -> None:
        os.close(self.fd)
