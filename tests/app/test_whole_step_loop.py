"""Whole steps through the runtime of `roverd run --sim`: a tap on the page (a `drive`, then a
`release` 50 ms later) drives the simulated rover one whole step with `[drive]
whole_step_per_press`, and a fifth of one without; a STOP in that step, and a release that is
no lift of the finger, stop it at once."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from test_one_runtime import GAP_S, Phone, Script, phone_runtime, run_until_done

from roverd.app.config import parse_config
from roverd.app.lab.virtual_time import VirtualTimeLoop, run
from roverd.core.remote import ReleaseMessage, StopMessage
from roverd.ports import RemoteHub

pytestmark = pytest.mark.timeout(120)


class StoppingPhone(Phone):
    """The phone of test_one_runtime, which also presses STOP `stop_after_s` after the script's
    first press began (its script: a mode, then the press)."""

    def __init__(self, script: Script, stop_after_s: float | None, lifted: bool = True) -> None:
        super().__init__(script)
        self.stop_after_s = stop_after_s
        self.release = ReleaseMessage(up=lifted)  # (not lifted: a lost touch, window or page)

    async def run(self, hub: RemoteHub) -> None:
        async def stop() -> None:
            if self.stop_after_s is not None:
                # Phone waits 0.5 s before its script, and GAP_S after the mode
                await asyncio.sleep(0.5 + GAP_S + self.stop_after_s)
                hub.receive("phone", StopMessage())

        stopper = asyncio.create_task(stop())
        try:
            await super().run(hub)
        finally:
            stopper.cancel()


def driven_m(tmp_path: Path, whole_step: bool, script: Script, stop_after_s: float | None = None,
             lifted: bool = True) -> float:
    """How far the simulated rover drove for the script (metres, its odometer)."""
    config = parse_config({"camera": {"source": "sim"}, "link": {"kind": "sim"},
                           "drive": {"whole_step_per_press": whole_step}}, "<whole steps>")
    phone = StoppingPhone(script, stop_after_s, lifted)
    runtime, body = phone_runtime(config, tmp_path, phone)
    assert body is not None

    async def main() -> float:
        await run_until_done(runtime, phone)
        assert [r for r in phone.replies if r.type == "error"] == []
        return body.rover.odometer

    return run(main(), VirtualTimeLoop())


TAP: Script = (("training", 0.0), ("F", 0.05))
ONE_STEP: Script = (("training", 0.0), ("F", 0.4))  # held past the step's end, let go before the next


def test_a_tap_of_50_ms_drives_one_whole_step_through_the_page(tmp_path: Path) -> None:
    whole = driven_m(tmp_path / "whole", True, TAP)
    held = driven_m(tmp_path / "held", True, ONE_STEP)
    cut = driven_m(tmp_path / "cut", False, TAP)
    assert whole == pytest.approx(held, rel=0.1)  # the tap's step is the whole step a hold drives
    assert cut < 0.4 * held  # without whole steps the release cut it short


def test_stop_in_the_whole_step_stops_the_rover_at_once(tmp_path: Path) -> None:
    held = driven_m(tmp_path / "held", True, ONE_STEP)
    stopped = driven_m(tmp_path / "stopped", True, TAP, stop_after_s=0.1)
    assert stopped < 0.6 * held  # stopped a third of the way through its step
    assert stopped > driven_m(tmp_path / "cut", False, TAP)  # (it did drive on after the release)


def test_a_release_that_is_no_lift_stops_the_whole_step_at_once(tmp_path: Path) -> None:
    """The page's release on a lost touch, a lost window or a hidden page has no `up`."""
    lost = driven_m(tmp_path / "lost", True, TAP, lifted=False)
    assert lost == driven_m(tmp_path / "cut", False, TAP)  # as without whole steps
    assert lost < 0.4 * driven_m(tmp_path / "held", True, ONE_STEP)
