"""The mode state machine: events in, effects out, time as a parameter."""

from __future__ import annotations

from typing import Any

import pytest

from roverd.core import mode_events as ev
from roverd.core.commands import Command
from roverd.core.mode_events import Mode
from roverd.core.modes import ModeMachine
from roverd.errors import InputError

F, L, R = Command.FORWARD, Command.LEFT, Command.RIGHT
TIMING = ev.DriveTiming(step_s=0.3, interval_s=0.5)


def kinds(effects: list[ev.Effect]) -> list[str]:
    return [type(e).__name__ for e in effects]


def machine(mode: Mode = Mode.IDLE, **kw: Any) -> ModeMachine:
    m = ModeMachine(TIMING, **kw)
    if mode is not Mode.IDLE:
        m.handle(ev.ModeRequested(mode), 0.0)
    return m


def test_timing_rejects_step_longer_than_interval() -> None:
    with pytest.raises(InputError, match="step_s"):
        ev.DriveTiming(step_s=0.6, interval_s=0.5)


def test_turn_steps_drive_for_their_own_duration() -> None:
    m = ModeMachine(ev.DriveTiming(step_s=0.3, interval_s=0.5, turn_step_s=0.15))
    m.handle(ev.DriveHeld(L), 2.0)
    assert m.next_deadline() == pytest.approx(2.15)
    assert kinds(m.tick(2.15)) == ["StopMotors"]
    with pytest.raises(InputError, match="turn_step_s"):
        ev.DriveTiming(step_s=0.3, interval_s=0.5, turn_step_s=0.7)


def test_train_vision_step_samples_then_drives_then_stops_at_step_end() -> None:
    m = machine(Mode.TRAIN_VISION)
    assert kinds(m.handle(ev.DriveHeld(F), 1.0)) == ["TakeRoadSample", "Drive"]
    assert m.next_deadline() == pytest.approx(1.3)
    assert m.handle(ev.DriveHeld(F), 1.1) == []  # a repeat changes nothing
    assert kinds(m.tick(1.3)) == ["StopMotors"]
    assert m.next_deadline() == pytest.approx(1.5)
    assert kinds(m.tick(1.5)) == ["TakeRoadSample", "Drive"]  # still held: next step


def test_training_records_case_with_the_command() -> None:
    m = machine(Mode.TRAINING)
    effects = m.handle(ev.DriveHeld(L), 0.0)
    assert effects == [ev.RecordCase(L), ev.Drive(L)]


def test_idle_drives_without_sampling() -> None:
    m = machine()
    assert m.handle(ev.DriveHeld(R), 0.0) == [ev.Drive(R)]


def test_release_in_manual_mode_stops_motors_and_ends_steps() -> None:
    m = machine(Mode.TRAINING)
    m.handle(ev.DriveHeld(F), 0.0)
    assert kinds(m.handle(ev.Released("hold timeout"), 0.1)) == ["StopMotors"]
    assert m.next_deadline() is None
    assert m.tick(5.0) == []


def test_a_command_changed_mid_step_starts_at_the_next_step() -> None:
    m = machine()
    m.handle(ev.DriveHeld(F), 0.0)
    assert m.handle(ev.DriveHeld(L), 0.1) == []  # paced: the F step runs on
    assert m.tick(0.3) == [ev.StopMotors("step end")]
    assert m.tick(0.5) == [ev.Drive(L)]


def test_steps_are_paced_by_the_interval_whatever_the_message_rate() -> None:
    m = machine(Mode.TRAINING)
    effects: list[ev.Effect] = []
    t = 0.0
    for i in range(400):  # 40 command changes a second for 10 s
        t = i / 40.0
        effects += m.handle(ev.DriveHeld((F, L, R)[i % 3]), t)
        effects += m.tick(t)
    cases = [e for e in effects if isinstance(e, ev.RecordCase)]
    assert len(cases) <= int(t / TIMING.interval_s) + 1  # one per interval, not one per message
    assert len([e for e in effects if isinstance(e, ev.Drive)]) == len(cases)


def test_held_step_continues_without_stop_when_step_fills_interval() -> None:
    m = ModeMachine(ev.DriveTiming(0.5, 0.5))
    m.handle(ev.DriveHeld(F), 0.0)
    assert m.tick(0.5) == [ev.Drive(F)]


def test_estop_latches_until_reset_and_cancels_evolution() -> None:
    m = machine(Mode.TRAINING, cases_ready=True)
    assert m.evolving
    effects = m.handle(ev.StopPressed("phone"), 1.0)
    assert kinds(effects) == ["EmergencyStop", "StopEvolution", "ModeChanged"]
    assert m.mode is Mode.ESTOP and m.estop
    assert kinds(m.handle(ev.DriveHeld(F), 1.1)) == ["Rejected"]
    assert kinds(m.handle(ev.ModeRequested(Mode.TRAINING), 1.2)) == ["Rejected"]
    assert m.mode is Mode.ESTOP
    assert kinds(m.handle(ev.ResetPressed("phone"), 1.3)) == ["ModeChanged"]
    assert m.mode.value == "idle"


def test_evolution_starts_when_every_command_has_enough_cases() -> None:
    m = machine(Mode.TRAINING)
    assert m.handle(ev.CasesChanged((10, 10, 9), False), 0.0) == []
    assert m.handle(ev.CasesChanged((10, 10, 10), True), 0.0) == [ev.StartEvolution()]
    assert m.handle(ev.CasesChanged((11, 10, 10), True), 0.0) == []  # already running
    assert kinds(m.handle(ev.ModeRequested(Mode.IDLE), 1.0)) == [
        "StopMotors",
        "StopEvolution",
        "ModeChanged",
    ]


def test_autonomous_needs_a_controller() -> None:
    m = machine()
    assert kinds(m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)) == ["Rejected"]
    m.handle(ev.ControllerChanged(True), 0.0)
    effects = m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    assert kinds(effects) == ["StopMotors", "ModeChanged", "RequestDecision"]


def test_autonomous_drives_decisions_stepwise() -> None:
    m = machine(has_controller=True)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    assert m.next_deadline() is None  # waiting for the decision
    assert m.handle(ev.Decided(R), 0.05) == [ev.Drive(R)]
    assert kinds(m.tick(0.35)) == ["StopMotors"]
    assert kinds(m.tick(0.55)) == ["RequestDecision"]
    assert m.handle(ev.Decided(None), 0.6) == []  # no fresh frame: retry next interval
    assert m.next_deadline() == pytest.approx(1.1)


def test_manual_command_takes_over_autonomous() -> None:
    m = machine(has_controller=True)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    effects = m.handle(ev.DriveHeld(L), 0.1)
    assert kinds(effects) == ["StopMotors", "ModeChanged", "Drive"]
    assert m.mode is Mode.IDLE
    assert m.handle(ev.Decided(F), 0.2) == []  # a late decision is ignored


def test_fault_stops_and_blocks_driving_until_cleared() -> None:
    m = machine(Mode.TRAINING)
    m.handle(ev.DriveHeld(F), 0.0)
    assert kinds(m.handle(ev.FaultRaised("camera", "stale"), 0.1)) == ["StopMotors"]
    assert m.handle(ev.FaultRaised("camera", "stale"), 0.2) == []  # once per fault
    assert m.tick(2.0) == []
    assert m.next_deadline() is None
    # Cleared while still held: driving resumes with a new step (and a new case).
    assert kinds(m.handle(ev.FaultCleared("camera"), 2.1)) == ["RecordCase", "Drive"]


def test_fault_pauses_autonomous_and_resumes_after_clearing() -> None:
    m = machine(has_controller=True)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    m.handle(ev.Decided(F), 0.0)
    assert kinds(m.handle(ev.FaultRaised("link", "port gone"), 0.1)) == ["StopMotors"]
    assert m.handle(ev.Decided(F), 0.2) == []
    assert m.handle(ev.FaultRaised("watchdog", "lag"), 0.3) == [ev.StopMotors("fault watchdog: lag")]
    assert m.handle(ev.FaultCleared("link"), 0.4) == []  # another fault still active
    assert kinds(m.handle(ev.FaultCleared("watchdog"), 0.5)) == ["RequestDecision"]


def test_drive_rejected_while_faulted() -> None:
    m = machine()
    m.handle(ev.FaultRaised("link", "down"), 0.0)
    (effect,) = m.handle(ev.DriveHeld(F), 0.1)
    assert isinstance(effect, ev.Rejected) and "link: down" in effect.reason


def test_release_in_autonomous_keeps_driving() -> None:
    m = machine(has_controller=True)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    assert m.handle(ev.Released("driver disconnected"), 0.1) == []
    assert m.mode is Mode.AUTONOMOUS


def coached(window: float = 0.0) -> ModeMachine:
    m = ModeMachine(TIMING, has_controller=True, cases_ready=True, coaching=True, approval_window_s=window)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    return m


def test_coaching_press_overrides_one_step_and_records_a_correction() -> None:
    m = coached()
    effects = m.handle(ev.DriveHeld(L), 0.1)  # a decision is pending: it is overridden
    assert effects == [ev.Intervened(L), ev.RecordCase(L, "correction"), ev.Drive(L)]
    assert m.mode is Mode.AUTONOMOUS and m.interventions == 1
    assert m.handle(ev.Decided(F), 0.15) == []  # the pending decision is not driven
    assert m.handle(ev.DriveHeld(L), 0.2) == []  # a repeat of the held press
    assert kinds(m.tick(0.4)) == ["StopMotors"]
    # held over the next interval: another overridden step, another correction
    assert m.tick(0.6) == [ev.RecordCase(L, "correction"), ev.Drive(L)]
    assert m.handle(ev.Released("up"), 0.7) == []  # the step runs to its end
    assert kinds(m.tick(0.9)) == ["StopMotors"]
    assert kinds(m.tick(1.1)) == ["RequestDecision"]  # the controller drives again
    assert m.handle(ev.Decided(R), 1.15) == [ev.Drive(R)]  # no window: no approval
    assert m.interventions == 1


def test_steps_within_the_approval_window_are_recorded_as_approvals() -> None:
    m = coached(window=1.0)
    assert m.handle(ev.Decided(F), 0.05) == [ev.Drive(F)]  # nobody corrected yet
    m.handle(ev.DriveHeld(R), 0.6)
    m.handle(ev.Released("up"), 0.7)
    m.tick(1.0)
    assert kinds(m.tick(1.2)) == ["RequestDecision"]
    # driven now, approved only once a person could have objected: the next decision + 0.7 s
    assert m.handle(ev.Decided(F, 7), 1.25) == [ev.Drive(F)]
    assert m.next_deadline() == pytest.approx(1.55)  # the step's end comes first
    m.tick(1.6)
    m.tick(1.75)
    assert m.handle(ev.Decided(F, 8), 1.8) == [ev.Drive(F)]  # 1.2 s after the press: too late
    assert not [e for e in m.tick(2.44) if isinstance(e, ev.RecordCase)]
    assert ev.RecordCase(F, "approval", 7) in m.tick(2.45)  # labelled on its decision's frame
    with pytest.raises(InputError, match="approval_window_s"):
        ModeMachine(TIMING, approval_window_s=-1.0)


def test_coaching_keeps_evolution_running_into_autonomous_and_starts_it_there() -> None:
    m = ModeMachine(TIMING, has_controller=True, coaching=True)
    m.handle(ev.ModeRequested(Mode.TRAINING), 0.0)
    assert m.handle(ev.CasesChanged((10, 10, 10), True), 0.0) == [ev.StartEvolution()]
    assert "StopEvolution" not in kinds(m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.1))
    assert "StopEvolution" in kinds(m.handle(ev.ModeRequested(Mode.IDLE), 0.2))
    assert ev.StartEvolution() in m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.3)
    thesis = ModeMachine(TIMING, has_controller=True, cases_ready=True)
    assert "StartEvolution" not in kinds(thesis.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0))


def test_a_stop_that_finds_the_estop_latched_costs_nothing() -> None:
    m = machine()
    assert kinds(m.handle(ev.StopPressed("c1"), 0.0)) == ["EmergencyStop", "ModeChanged"]
    for _ in range(1000):
        assert m.handle(ev.StopPressed("c2"), 0.1) == []
    assert m.repeated_stops == 1000 and m.estop
    assert kinds(m.handle(ev.ResetPressed("c1"), 0.2)) == ["ModeChanged"]
    assert "EmergencyStop" in kinds(m.handle(ev.StopPressed("c1"), 0.3))  # a new stop acts


# --------------------------------------------------------------------------- supervised autonomy


def supervised(**kw: object) -> ModeMachine:
    m = ModeMachine(TIMING, needs_watcher=True, has_controller=True, **kw)  # type: ignore[arg-type]
    m.handle(ev.SupervisionChanged(True, "web-1 connected"), 0.0)
    return m


def test_nobody_watching_stops_autonomous_and_goes_idle_saying_why() -> None:
    m = supervised()
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    m.handle(ev.Decided(F), 0.0)
    effects = m.handle(ev.SupervisionChanged(False, "web-1 left"), 0.2)
    assert kinds(effects)[0] == "StopMotors" and m.mode is Mode.IDLE
    change = next(e for e in effects if isinstance(e, ev.ModeChanged))
    assert change.old is Mode.AUTONOMOUS and "nobody watching: web-1 left" in change.reason
    assert m.tick(10.0) == [] and m.next_deadline() is None  # nothing drives by itself
    # a watcher coming back does not resume: a person must ask again
    assert m.handle(ev.SupervisionChanged(True, "web-2 connected"), 11.0) == []
    assert m.mode is Mode.IDLE
    assert "RequestDecision" in kinds(m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 12.0))


def test_autonomous_is_refused_while_nobody_watches() -> None:
    m = ModeMachine(TIMING, needs_watcher=True, has_controller=True)
    effects = m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    assert kinds(effects) == ["Rejected"] and "nobody is watching" in effects[0].reason  # type: ignore[union-attr]
    # without supervision (the simulator's operator is always there) it is not needed
    assert m.watched is False and ModeMachine(TIMING, has_controller=True).watched is True


def test_no_approval_is_recorded_once_nobody_watches() -> None:
    m = supervised(coaching=True, approval_window_s=30.0)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    m.handle(ev.DriveHeld(L), 0.1)  # a correction: approvals follow while watched
    m.handle(ev.Released("up"), 0.2)
    m.tick(0.6)
    m.handle(ev.Decided(F, 3), 0.6)
    assert ev.RecordCase(F, "approval", 3) in m.tick(1.8)  # nobody objected
    m.tick(2.0)
    m.handle(ev.Decided(F, 4), 2.0)  # pending when the watch ends: never recorded
    m.handle(ev.SupervisionChanged(False, "silent"), 2.1)
    assert not [e for e in m.tick(5.0) if isinstance(e, ev.RecordCase)]
    m.handle(ev.SupervisionChanged(True, "back"), 5.1)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 5.1)
    effects = m.handle(ev.Decided(F), 5.1)  # a new session: no approvals before a correction
    assert ev.Drive(F) in effects and not [e for e in effects if isinstance(e, ev.RecordCase)]


def test_supervision_changes_nothing_in_manual_modes() -> None:
    m = supervised()
    m.handle(ev.ModeRequested(Mode.TRAINING), 0.0)
    m.handle(ev.DriveHeld(F), 0.0)
    assert m.handle(ev.SupervisionChanged(False, "left"), 0.1) == []
    assert m.mode is Mode.TRAINING


# --------------------------------------------------------------------------- honest coaching labels


def lagged(mode: Mode, lag: float = 0.6, window: float = 30.0) -> ModeMachine:
    m = ModeMachine(TIMING, has_controller=True, coaching=True, approval_window_s=window,
                    press_lag_s=lag)
    m.handle(ev.ModeRequested(mode), 0.0)
    return m


def recorded(effects: list[ev.Effect]) -> list[ev.RecordCase]:
    return [e for e in effects if isinstance(e, ev.RecordCase)]


def test_a_press_before_the_margin_drops_the_pending_approval_and_labels_the_decision_frame() -> None:
    m = lagged(Mode.AUTONOMOUS)
    m.handle(ev.DriveHeld(L), 0.0)  # a first correction opens the approval window
    m.handle(ev.Released("up"), 0.1)
    m.tick(0.5)
    m.handle(ev.Decided(F, 11), 0.5)  # approval pending until 0.5 + 0.5 + 0.7
    m.tick(0.8)
    m.tick(1.0)
    m.handle(ev.Decided(F, 12), 1.0)
    # 0.6 s after decision 11 (a reaction time) the person objects, in the middle of a step:
    # decision 12 began within the press lag and takes the press; decision 11 is not approved
    effects = m.handle(ev.DriveHeld(R), 1.1)
    assert recorded(effects) == [ev.RecordCase(R, "correction", 12)]
    assert not [e for e in recorded(m.tick(10.0)) if e.kind == "approval"]


def test_a_press_relabels_every_decision_within_the_lag_even_unwatched() -> None:
    m = lagged(Mode.AUTONOMOUS, lag=0.6, window=0.0)  # no approvals at all
    m.handle(ev.Decided(F, 1), 0.0)
    m.tick(0.5)
    assert recorded(m.handle(ev.Decided(F, 2), 0.5)) == []
    effects = m.handle(ev.DriveHeld(L), 0.55)  # a reaction to decision 1's scene
    assert recorded(effects) == [ev.RecordCase(L, "correction", 1), ev.RecordCase(L, "correction", 2)]
    assert ev.Drive(L) in effects  # the override drives at once


def test_a_correction_keeps_its_first_step_and_a_release_drops_the_held_repeats() -> None:
    m = lagged(Mode.AUTONOMOUS, lag=0.6)
    m.handle(ev.Decided(F, 5), 0.0)
    m.tick(0.3)
    effects = m.handle(ev.DriveHeld(L), 2.0)  # long after the last decision: its own frame
    # the press's own step is what the person chose: stored at once, with the press's command
    assert effects == [ev.Intervened(L), ev.RecordCase(L, "correction"), ev.Drive(L)]
    assert m.labels.dropped["unapproved"] == 1  # decision 5: no approval window was open
    assert recorded(m.tick(2.3)) == []
    assert kinds(m.tick(2.5)) == ["KeepFrame", "Drive"]  # held on: a repeat waits the lag
    m.tick(2.8)
    m.handle(ev.Released("up"), 2.9)  # the release reacts to the step of 2.5: dropped
    assert recorded(m.tick(10.0)) == []
    assert m.labels.dropped["repeat"] == 1


def test_training_repeats_wait_the_lag_and_a_change_of_command_relabels_them() -> None:
    m = lagged(Mode.TRAINING, lag=0.6)
    assert m.handle(ev.DriveHeld(L), 0.0) == [ev.RecordCase(L, "demonstration"), ev.Drive(L)]
    assert kinds(m.tick(0.3)) == ["StopMotors"]  # the step ends; held, the next begins at 0.5
    assert kinds(m.tick(0.5)) == ["KeepFrame", "Drive"]
    assert recorded(m.tick(0.6)) == []  # the repeat waits until 1.1
    # two thumbs: F pressed while L is held; the person saw the repeat of 0.5 go too far
    effects = m.handle(ev.DriveHeld(F), 0.9)
    assert recorded(effects) == [ev.RecordCase(F, "demonstration", None, 1)]
    assert m.labels.relabelled == 1
    assert "Drive" not in kinds(effects)  # paced: the new command drives at the next slot
    assert m.tick(1.0)[1:] == [ev.RecordCase(F, "demonstration"), ev.Drive(F)]


def test_a_one_thumb_tap_between_forward_holds_keeps_its_command() -> None:
    """The newcomer's taps: hold F, lift, travel, tap L, travel, F again. Under the old rule the
    next F press relabelled the tap's step as F (it began within the lag before that press)."""
    m = lagged(Mode.TRAINING, lag=0.6)
    effects: list[ev.Effect] = []
    for start in (0.0, 2.4, 4.8):
        effects += m.handle(ev.DriveHeld(F), start)
        for t in (0.3, 0.5, 0.8):
            effects += m.tick(start + t)
        effects += m.handle(ev.Released("up"), start + 1.0)  # drops F's repeat of 0.5
        effects += m.handle(ev.DriveHeld(L), start + 1.3)  # a turn step begins at once
        effects += m.tick(start + 1.45)
        effects += m.handle(ev.Released("up"), start + 1.55)
        effects += m.handle(ev.DriveHeld(F), start + 1.85)
        effects += m.tick(start + 2.15)
        effects += m.handle(ev.Released("up"), start + 2.2)
    drives = [e.command for e in effects if isinstance(e, ev.Drive)]
    assert drives.count(L) == 3
    assert [e.command for e in recorded(effects)].count(L) == 3
    assert m.labels.dropped["repeat"] == 3 and m.labels.relabelled == 0


def test_without_a_press_lag_cases_are_recorded_at_once_as_in_the_thesis() -> None:
    m = lagged(Mode.TRAINING, lag=0.0)
    assert m.handle(ev.DriveHeld(L), 0.0) == [ev.RecordCase(L), ev.Drive(L)]
    m = lagged(Mode.AUTONOMOUS, lag=0.0)
    m.handle(ev.Decided(F, 9), 0.0)
    assert recorded(m.handle(ev.DriveHeld(R), 0.2)) == [ev.RecordCase(R, "correction", None)]


def test_a_tap_keeps_its_case_but_a_release_drops_the_steps_the_hold_repeated() -> None:
    m = lagged(Mode.TRAINING, lag=0.6)
    assert recorded(m.handle(ev.DriveHeld(L), 0.0)) == [ev.RecordCase(L, "demonstration")]
    m.handle(ev.Released("up"), 0.2)  # a tap: the press's own step is what was asked for
    assert recorded(m.tick(0.6)) == []
    assert recorded(m.handle(ev.DriveHeld(F), 1.0)) == [ev.RecordCase(F, "demonstration")]
    m.tick(1.3)
    assert kinds(m.tick(1.5)) == ["KeepFrame", "Drive"]  # the hold repeats the step
    m.handle(ev.Released("up"), 1.7)  # reacting to the scene of 1.5: not wanted
    assert recorded(m.tick(5.0)) == []
    assert m.cases_dropped == 1 and m.labels.dropped["repeat"] == 1


def test_a_stop_keeps_the_press_s_own_step_and_drops_what_the_hold_repeated() -> None:
    m = lagged(Mode.TRAINING, lag=0.6)
    assert recorded(m.handle(ev.DriveHeld(L), 0.0)) == [ev.RecordCase(L, "demonstration")]
    m.tick(0.3)
    assert kinds(m.tick(0.5)) == ["KeepFrame", "Drive"]  # a repeat, tag 1
    effects = m.handle(ev.StopPressed("c1"), 0.55)
    assert kinds(effects)[0] == "EmergencyStop"  # safety first
    assert recorded(effects) == []
    assert recorded(m.tick(5.0)) == []
    assert m.labels.dropped["interrupted"] == 1
