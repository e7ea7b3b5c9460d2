"""The motor gate: every drive and stop goes through here, logged, bounded in time, fail-safe."""

from __future__ import annotations

import asyncio

from roverd.app.daemon import Daemon
from roverd.core import modes
from roverd.core.commands import Command
from roverd.errors import RoverError

LINK_CALL_TIMEOUT_S = 0.5  # a drive/stop call that takes longer counts as a link fault
MOTOR_LOG_KEEP = 10_000  # newest motor actions kept in memory (a day of steps would be ~350k)


class Motors:
    """Drive, stop and the out-of-band stop; once `closing` is set nothing drives again."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.log: list[tuple[str, int, int]] = []  # (action, left, right), newest last
        self.closing = False

    def _record(self, action: str, left: int, right: int) -> None:
        self.log.append((action, left, right))
        if len(self.log) > 2 * MOTOR_LOG_KEEP:
            del self.log[:-MOTOR_LOG_KEEP]  # trimmed in bulk: appends stay O(1)

    def emergency(self, reason: str) -> bool:
        """The out-of-band stop, now; False (logged `estop_failed`, a link fault) if it failed."""
        d = self.daemon
        try:
            d.devices.link.emergency_stop()
        except Exception as error:  # any failure is reported, never taken for a stop
            detail = f"{type(error).__name__}: {error}"
            self._record("estop_failed", 0, 0)
            d.log("estop_failed", level="error", reason=reason, error=detail,
                  fix="the firmware stops the motors 0.5 s after the last line; check the link")
            d.events.put_nowait(modes.FaultRaised("link", f"e-stop failed: {detail}"))
            return False
        self._record("estop", 0, 0)
        d.log("motor", action="estop", reason=reason)
        return True

    async def stop(self, reason: str) -> None:
        """Stop the motors; a failing or slow link gets the out-of-band stop and a fault."""
        d = self.daemon
        self._record("stop", 0, 0)
        d.log("motor", action="stop", reason=reason)
        try:
            async with asyncio.timeout(LINK_CALL_TIMEOUT_S):
                await d.devices.link.stop()
        except (TimeoutError, RoverError, OSError) as error:
            self.emergency(f"stop failed: {error or type(error).__name__}")
            d.events.put_nowait(modes.FaultRaised("link", f"stop failed: {error}"))

    async def drive(self, command: Command) -> None:
        """Drive the wheels at `command`'s speeds (nothing once the daemon is closing)."""
        if self.closing:
            return
        d = self.daemon
        left, right = d.config.drive.wheels(command)
        self._record("drive", left, right)
        d.log("motor", action="drive", command=command.letter, left=left, right=right)
        try:
            async with asyncio.timeout(LINK_CALL_TIMEOUT_S):
                await d.devices.link.drive(left, right)
        except (TimeoutError, RoverError, OSError) as error:
            self.emergency(f"drive failed: {error or type(error).__name__}")
            d.events.put_nowait(modes.FaultRaised("link", f"drive failed: {error}"))
