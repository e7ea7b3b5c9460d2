"""Whole steps (`[drive] whole_step_per_press`): in a manual mode a press drives at least its
one whole step, and every stop path still stops at once (roverd.core.modes)."""

from __future__ import annotations

import pytest

from roverd.core import mode_events as ev
from roverd.core.commands import Command
from roverd.core.mode_events import STEP_END, Mode
from roverd.core.modes import ModeMachine

F, L, R = Command.FORWARD, Command.LEFT, Command.RIGHT
TIMING = ev.DriveTiming(step_s=0.3, interval_s=0.5, turn_step_s=0.15)
LET_GO = ev.Released("released", let_go=True)


def machine(mode: Mode = Mode.TRAINING, whole_step: bool = True) -> ModeMachine:
    m = ModeMachine(TIMING, whole_step=whole_step)
    if mode is not Mode.IDLE:
        m.handle(ev.ModeRequested(mode), 0.0)
    return m


def stops(effects: list[ev.Effect]) -> list[ev.Effect]:
    return [e for e in effects if isinstance(e, ev.StopMotors | ev.EmergencyStop)]


def drives(effects: list[ev.Effect]) -> list[ev.Effect]:
    return [e for e in effects if isinstance(e, ev.Drive)]


@pytest.mark.parametrize("mode", [Mode.IDLE, Mode.TRAIN_VISION, Mode.TRAINING])
def test_a_tap_of_50_ms_drives_one_whole_step(mode: Mode) -> None:
    m = machine(mode)
    assert drives(m.handle(ev.DriveHeld(F), 1.0)) == [ev.Drive(F)]
    assert m.handle(LET_GO, 1.05) == []  # let go: the step runs on
    assert m.motion is F and m.next_deadline() == pytest.approx(1.3)
    assert m.tick(1.2) == []
    assert m.tick(1.3) == [ev.StopMotors(STEP_END)]  # the whole step, then the motors stop
    assert m.next_deadline() is None and m.tick(1.5) == []  # one step: no repeat


def test_without_whole_steps_the_tap_is_cut_short() -> None:
    m = machine(whole_step=False)
    m.handle(ev.DriveHeld(F), 1.0)
    assert stops(m.handle(LET_GO, 1.05)) == [ev.StopMotors("released: released")]
    assert m.motion is None


def test_the_tap_stores_one_case_with_its_command() -> None:
    m = machine()
    effects = m.handle(ev.DriveHeld(L), 1.0) + m.handle(LET_GO, 1.05) + m.tick(1.15) + m.tick(2.0)
    assert [e for e in effects if isinstance(e, ev.RecordCase)] == [ev.RecordCase(L, "demonstration")]
    assert m.labels.begun == m.labels.stored == 1 and sum(m.labels.untaught.values()) == 0


def test_stop_in_the_whole_step_stops_at_once() -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    m.handle(LET_GO, 1.05)
    assert m.motion is F  # the whole step runs
    effects = m.handle(ev.StopPressed("web-1"), 1.1)
    assert isinstance(effects[0], ev.EmergencyStop) and m.estop
    assert m.motion is None and m.next_deadline() is None
    assert m.tick(1.3) == [] and m.tick(1.5) == []  # nothing drives, nothing stops twice


@pytest.mark.parametrize("event", [
    ev.Released("hold timeout: drive repeat late"),  # the dead-man
    ev.Released("driver disconnected"),  # a lost link to the page
    ev.Released("driver changed"),
    ev.FaultRaised("link", "lost"),
    ev.FaultRaised("camera", "stale"),
    ev.ModeRequested(Mode.IDLE),
])
def test_every_other_stop_path_in_the_whole_step_stops_at_once(event: ev.Event) -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    m.handle(LET_GO, 1.05)
    assert m.motion is F  # the whole step runs
    assert stops(m.handle(event, 1.1))  # the motors stop now, not at the step's end
    assert m.motion is None and drives(m.tick(1.3) + m.tick(1.5) + m.tick(3.0)) == []


@pytest.mark.parametrize("reason", ["hold timeout: drive repeat late", "driver disconnected"])
def test_a_dead_man_expiry_or_a_lost_driver_is_no_let_go(reason: str) -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    assert stops(m.handle(ev.Released(reason), 1.05))  # held, not let go of: stops at once
    assert m.motion is None


def test_a_release_after_the_first_step_stops_at_once() -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 0.0)
    m.handle(LET_GO, 0.05)
    assert m.tick(0.2) == [] and m.tick(0.3) == [ev.StopMotors(STEP_END)]  # a tap: its whole step
    m.handle(ev.DriveHeld(F), 1.0)  # a hold over two steps
    for k in range(1, 5):
        m.handle(ev.DriveHeld(F), 1.0 + k * 0.1)
        m.tick(1.0 + k * 0.1)
    assert drives(m.tick(1.5)) == [ev.Drive(F)]  # the hold's second step
    assert stops(m.handle(LET_GO, 1.6)) == [ev.StopMotors("released: released")]
    assert m.motion is None and m.tick(1.8) == []


def test_a_release_between_the_first_step_and_the_next_stops_nothing_more() -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    assert m.tick(1.3) == [ev.StopMotors(STEP_END)]
    m.handle(LET_GO, 1.4)
    assert m.tick(1.5) == [] and m.next_deadline() is None  # no second step


def test_a_tap_before_its_step_is_due_drives_its_whole_step_when_due() -> None:
    """One thumb: a tap of F, then a tap of L before the next step is due: L's step is owed."""
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    m.handle(LET_GO, 1.05)
    assert m.tick(1.3) == [ev.StopMotors(STEP_END)]
    assert m.handle(ev.DriveHeld(L), 1.35) == []  # the next step is due at 1.5
    assert m.handle(LET_GO, 1.4) == []
    assert m.tick(1.5) == [ev.RecordCase(L, "demonstration"), ev.Drive(L)]
    assert m.tick(1.65) == [ev.StopMotors(STEP_END)]
    assert m.next_deadline() is None
    assert m.labels.stored == 2 and sum(m.labels.untaught.values()) == 0


def test_an_owed_step_is_dropped_by_a_stop_path_and_said() -> None:
    for event in (ev.FaultRaised("camera", "stale"), ev.StopPressed("web-1"),
                  ev.Released("driver disconnected"), ev.ModeRequested(Mode.IDLE)):
        m = machine()
        m.handle(ev.DriveHeld(F), 1.0)
        m.tick(1.3)
        m.handle(ev.DriveHeld(L), 1.35)
        m.handle(LET_GO, 1.4)
        effects = m.handle(event, 1.45)
        assert [e for e in effects if isinstance(e, ev.Untaught)] == [ev.Untaught(L, "no step")], event
        assert drives(m.tick(1.5) + m.tick(2.0)) == [], event


def test_another_press_replaces_an_owed_step() -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    m.tick(1.3)
    m.handle(ev.DriveHeld(L), 1.35)
    m.handle(LET_GO, 1.38)
    assert m.handle(ev.DriveHeld(R), 1.4) == [ev.Untaught(L, "no step")]
    m.handle(LET_GO, 1.42)
    assert drives(m.tick(1.5)) == [ev.Drive(R)] and m.tick(1.65) == [ev.StopMotors(STEP_END)]
    assert m.labels.stored == 2 and m.labels.untaught["no step"] == 1


def test_a_let_go_during_a_repeat_of_another_press_stops_it_at_once() -> None:
    """A second thumb on L while F's hold repeats, L let go of before its step: F's repeat
    stops now (it is no first step), and L's owed step begins when due."""
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    m.tick(1.3)
    assert drives(m.tick(1.5)) == [ev.Drive(F)]  # F's second step
    assert m.handle(ev.DriveHeld(L), 1.6) == []
    assert stops(m.handle(LET_GO, 1.65)) == [ev.StopMotors("released: released")]
    assert drives(m.tick(2.0)) == [ev.Drive(L)] and m.tick(2.15) == [ev.StopMotors(STEP_END)]


def test_a_change_of_command_with_a_second_thumb_owes_the_new_press_its_step() -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 1.0)
    assert m.handle(ev.DriveHeld(L), 1.1) == []  # F's first step runs on
    m.handle(LET_GO, 1.2)  # L let go of before its step began: owed, F's step ends on time
    assert m.tick(1.3) == [ev.StopMotors(STEP_END)]
    assert drives(m.tick(1.5)) == [ev.Drive(L)] and m.tick(1.65) == [ev.StopMotors(STEP_END)]


def test_a_coached_override_is_unchanged() -> None:
    """Autonomous is no manual mode: a release there never stopped an override step anyway."""
    m = ModeMachine(TIMING, whole_step=True, has_controller=True, coaching=True)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    m.handle(ev.Decided(F, 1), 0.05)
    assert drives(m.handle(ev.DriveHeld(L), 0.1)) == [ev.Drive(L)]
    assert stops(m.handle(LET_GO, 0.15)) == []
    assert m.tick(0.25) == [ev.StopMotors(STEP_END)]
