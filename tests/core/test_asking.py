"""The rover asks for help: an unsure decision in coached Autonomous stands the rover still and
asks; a press answers it with an `asked` case, "go on" with an approval where the page saw the
frame; a stop, a fault, a mode change or the end of watching drops the question. After an
answer (or a "go on" only) the next `ask_quiet_steps` decisions are driven without asking."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roverd.core import mode_events as ev
from roverd.core.commands import COMMANDS, Command
from roverd.core.mode_events import Mode
from roverd.core.modes import ModeMachine, QuietAfter

F, L, R = Command.FORWARD, Command.LEFT, Command.RIGHT
TIMING = ev.DriveTiming(step_s=0.3, interval_s=0.5, turn_step_s=0.15)


def asking(ask: bool = True, lag: float = 0.6, watcher: bool = False, quiet: int = 0,
           silent: bool = True, after: QuietAfter = "answer", forward: bool = True) -> ModeMachine:
    m = ModeMachine(TIMING, has_controller=True, cases_ready=True, coaching=True, approval_window_s=5.0,
                    press_lag_s=lag, ask_for_help=ask, needs_watcher=watcher, ask_quiet_steps=quiet,
                    ask_quiet_after=after, ask_silent_approvals=silent, ask_forward=forward)
    if watcher:
        m.handle(ev.SupervisionChanged(True, "page"), 0.0)
    assert ev.RequestDecision() in m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    return m


def test_an_unsure_decision_is_not_driven_and_the_rover_asks() -> None:
    m = asking()
    effects = m.handle(ev.Decided(L, 7, sure=False), 0.05)
    assert effects == [ev.Asked(L, 7)]
    assert m.question == (L, 7) and m.questions["asked"] == 1
    assert m.next_deadline() is None  # nothing drives, nothing is asked for, while it waits
    assert m.tick(30.0) == []
    assert m.labels.waiting == 1


def test_a_sure_decision_and_asking_off_drive_as_before() -> None:
    assert asking().handle(ev.Decided(L, 7, sure=True), 0.05) == [ev.Drive(L)]
    assert asking(ask=False).handle(ev.Decided(L, 7, sure=False), 0.05) == [ev.Drive(L)]


def test_a_press_answers_with_an_asked_case_on_the_frame_asked_about() -> None:
    m = asking()
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    effects = m.handle(ev.DriveHeld(R), 4.0)  # long after the lag: a question has no deadline
    assert ev.RecordCase(R, "asked", 7) in effects
    assert ev.Answered("press") in effects and ev.Drive(R) in effects
    assert sum(isinstance(e, ev.RecordCase) for e in effects) == 1  # no second case of the scene
    assert m.question is None and m.questions["press"] == 1
    assert m.labels.dropped["duplicate"] == 1


def test_go_on_drives_the_rovers_command_and_approves_it_only_when_seen() -> None:
    m = asking()
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    effects = m.handle(ev.GoOn(9), 2.0)
    assert effects == [ev.RecordCase(L, "approval", 7), ev.Answered("go on", True), ev.Drive(L)]
    assert m.questions["go on"] == 1
    m.tick(2.15)
    assert ev.RequestDecision() in m.tick(2.5)
    assert m.labels.waiting == 0  # the step driven after "go on" waits for no second approval
    m.handle(ev.Decided(F, 10, sure=False), 2.55)
    unseen = m.handle(ev.GoOn(9), 3.0)  # the page showed an older frame than the one asked about
    assert unseen == [ev.Answered("go on", False), ev.Drive(F)]
    assert m.labels.dropped["unseen"] == 1
    assert m.handle(ev.GoOn(12), 3.1) == [ev.Rejected("go on", "the rover is not asking")]


def test_nobody_watching_a_stop_or_a_fault_drops_the_question() -> None:
    m = asking(watcher=True)
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    m.handle(ev.SupervisionChanged(False, "web-1 left"), 1.0)
    assert m.mode is Mode.IDLE and m.question is None and m.labels.dropped["interrupted"] == 1
    m = asking()
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    m.handle(ev.FaultRaised("camera", "stale"), 1.0)
    assert m.question is None
    assert ev.RequestDecision() in m.handle(ev.FaultCleared("camera"), 1.5)  # it decides afresh
    m.handle(ev.Decided(L, 8, sure=False), 1.55)
    m.handle(ev.StopPressed("web-1"), 2.0)
    assert m.question is None and m.labels.waiting == 0


def _decide(m: ModeMachine, command: Command, seq: int, t: float, sure: bool = False) -> list[ev.Effect]:
    """Tick through the deadlines from `t` until the machine asks for a decision (within two
    intervals), then hand it the decision."""
    for _ in range(4):
        deadline = m.next_deadline()
        assert deadline is not None
        t = max(t, deadline)
        if ev.RequestDecision() in m.tick(t):
            return m.handle(ev.Decided(command, seq, sure=sure), t + 0.05)
    raise AssertionError("no decision asked for")


def test_after_a_press_answer_the_next_quiet_steps_are_driven_without_asking() -> None:
    m = asking(quiet=2)
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    assert ev.Drive(R) in m.handle(ev.DriveHeld(R), 2.0)
    m.handle(ev.Released("up"), 2.1)
    assert m.quiet == 2
    assert _decide(m, L, 8, 2.5) == [ev.Drive(L)]  # unsure, but quiet: driven
    assert _decide(m, F, 9, 3.0, sure=True) == [ev.Drive(F)]  # a sure one counts too
    assert m.quiet == 0 and m.questions["quiet"] == 1
    assert _decide(m, L, 10, 3.5) == [ev.Asked(L, 10)]  # the quiet is over: it asks again
    assert m.questions["asked"] == 2


def test_with_quiet_after_go_on_a_press_answer_starts_no_quiet() -> None:
    m = asking(quiet=2, after="go on")
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    m.handle(ev.DriveHeld(R), 1.0)
    m.handle(ev.Released("up"), 1.05)
    assert m.quiet == 0
    assert _decide(m, L, 8, 1.5) == [ev.Asked(L, 8)]  # the rover was wrong: it asks again
    m.handle(ev.GoOn(8), 2.5)
    assert m.quiet == 2
    assert _decide(m, L, 9, 3.0) == [ev.Drive(L)]


def test_an_unsure_step_driven_in_the_quiet_is_no_approval() -> None:
    for sure in (False, True):
        m = asking(quiet=1)
        m.handle(ev.Decided(L, 7, sure=False), 0.05)
        m.handle(ev.DriveHeld(R), 1.0)  # a press answer: a person corrected just now
        m.handle(ev.Released("up"), 1.05)
        assert _decide(m, L, 8, 1.5, sure=sure) == [ev.Drive(L)]
        effects = [e for t in (2.0, 2.6, 3.0, 4.0) for e in m.tick(t)]  # past any approval's time
        # a sure step is an approval as ever; the unsure one driven unasked is not
        assert (ev.RecordCase(L, "approval", 8) in effects) is sure
        assert m.labels.dropped["unapproved"] == int(not sure)
    m = asking(quiet=1)
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    assert ev.Answered("go on", True) in m.handle(ev.GoOn(7), 1.0)  # "go on" starts the quiet too
    assert m.quiet == 1
    assert _decide(m, L, 8, 1.5) == [ev.Drive(L)]
    assert _decide(m, L, 9, 2.0) == [ev.Asked(L, 9)]


def test_without_ask_forward_an_unsure_forward_step_is_driven_as_a_sure_one() -> None:
    m = asking(forward=False)
    assert m.handle(ev.Decided(L, 7, sure=False), 0.05) == [ev.Asked(L, 7)]  # a turn is asked about
    m.handle(ev.DriveHeld(R), 1.0)  # a press answer: a person corrected just now
    m.handle(ev.Released("up"), 1.05)
    assert _decide(m, F, 8, 1.5) == [ev.Drive(F)]  # an unsure forward step: driven unasked
    effects = [e for t in (2.0, 2.6, 3.0, 4.0) for e in m.tick(t)]  # past any approval's time
    assert ev.RecordCase(F, "approval", 8) in effects  # nobody objected: as a sure step
    assert m.labels.dropped["unapproved"] == 0
    assert (m.questions["forward"], m.questions["asked"], m.questions["quiet"]) == (1, 1, 0)
    assert asking(forward=False).handle(ev.Decided(F, 9, sure=True), 0.05) == [ev.Drive(F)]
    assert asking().handle(ev.Decided(F, 9, sure=False), 0.05) == [ev.Asked(F, 9)]  # the default asks


def test_a_press_in_the_quiet_takes_the_step_over_and_relabels_it() -> None:
    m = asking(quiet=3)
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    m.handle(ev.GoOn(7), 1.0)
    assert _decide(m, L, 8, 1.5) == [ev.Drive(L)]
    effects = m.handle(ev.DriveHeld(R), 1.6)  # within the lag: the press relabels the step
    assert ev.Drive(R) in effects and ev.RecordCase(R, "correction", 8) in effects
    assert m.question is None and m.quiet == 2  # a correction is no answer: the quiet goes on


@pytest.mark.parametrize("interrupt", ["stop", "fault", "idle", "unwatched"])
def test_a_stop_a_fault_a_mode_change_or_nobody_watching_ends_the_quiet(interrupt: str) -> None:
    m = asking(quiet=5, watcher=True)
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    m.handle(ev.GoOn(7), 1.0)
    assert m.quiet == 5
    if interrupt == "stop":
        m.handle(ev.StopPressed("web-1"), 1.2)
        m.handle(ev.ResetPressed("web-1"), 1.3)
    elif interrupt == "fault":
        m.handle(ev.FaultRaised("camera", "stale"), 1.2)
        assert m.quiet == 0
        assert ev.RequestDecision() in m.handle(ev.FaultCleared("camera"), 1.5)
        assert m.handle(ev.Decided(L, 8, sure=False), 1.55) == [ev.Asked(L, 8)]
        return
    elif interrupt == "idle":
        m.handle(ev.ModeRequested(Mode.IDLE), 1.2)
    else:
        m.handle(ev.SupervisionChanged(False, "web-1 left"), 1.2)
        m.handle(ev.SupervisionChanged(True, "page"), 1.3)
    assert m.quiet == 0
    assert ev.RequestDecision() in m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 2.0)
    assert m.handle(ev.Decided(L, 8, sure=False), 2.05) == [ev.Asked(L, 8)]


@pytest.mark.parametrize(("ask", "silent"), [(True, True), (True, False), (False, False)])
def test_without_silent_approvals_a_rover_that_asks_approves_only_on_go_on(ask: bool, silent: bool) -> None:
    m = asking(ask=ask, silent=silent)
    if ask:
        m.handle(ev.Decided(L, 7, sure=False), 0.05)
        m.handle(ev.DriveHeld(R), 1.0)  # a person corrected just now: within the approval window
    else:
        m.handle(ev.Decided(L, 7, sure=True), 0.05)
        m.tick(0.6)
        m.handle(ev.DriveHeld(R), 1.0)
    m.handle(ev.Released("up"), 1.05)
    assert _decide(m, F, 8, 1.5, sure=True) == [ev.Drive(F)]
    effects = [e for t in (2.0, 2.6, 3.0, 4.0) for e in m.tick(t)]
    approved = ev.RecordCase(F, "approval", 8) in effects
    assert approved is (silent or not ask)  # the key says nothing to a rover that does not ask
    if not approved:
        assert m.labels.dropped["unapproved"] == 1
    m = asking(silent=False)
    m.handle(ev.Decided(L, 7, sure=False), 0.05)
    assert m.handle(ev.GoOn(7), 1.0)[0] == ev.RecordCase(L, "approval", 7)  # "go on" still approves
    assert _decide(m, F, 8, 1.5, sure=True) == [ev.Drive(F)]
    assert ev.RecordCase(R, "correction", 8) in m.handle(ev.DriveHeld(R), 1.7)  # a press still relabels


def test_quiet_steps_must_not_be_negative_nor_start_on_anything_else() -> None:
    from roverd.errors import InputError, RoverError

    assert issubclass(InputError, RoverError)
    with pytest.raises(InputError, match="ask_quiet_steps"):
        ModeMachine(TIMING, ask_quiet_steps=-1)
    with pytest.raises(InputError, match="ask_quiet_after"):
        ModeMachine(TIMING, ask_quiet_after="press")  # type: ignore[arg-type]


Step = tuple[str, Command, float]
steps = st.lists(st.tuples(st.sampled_from(["unsure", "sure", "press", "go_on", "fault", "idle"]),
                           st.sampled_from(COMMANDS), st.floats(0.0, 1.5)), min_size=1, max_size=20)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps, st.sampled_from([0.0, 0.6]), st.sampled_from([0, 2]), st.sampled_from(["go on", "answer"]),
       st.booleans())
def test_every_question_ends_stored_or_dropped_and_counted(
        script: list[Step], lag: float, quiet: int, after: QuietAfter, forward: bool) -> None:
    """Invariant 1 of roverd.core.labels with questions: begun == stored + dropped + waiting,
    and a question's case is on its own frame, `asked` by a press or an approval by "go on";
    in the quiet after an answer no question is asked and no unsure step is approved; without
    `ask_forward` an unsure forward step is never asked about."""
    m = asking(lag=lag, quiet=quiet, after=after, forward=forward)
    unsure: set[int] = set()
    t, seq = 0.0, 0
    effects: list[ev.Effect] = []
    asked: dict[int, Command] = {}
    for what, command, wait in script:
        t += wait
        effects += m.tick(t)
        if what in ("unsure", "sure") and m.awaiting_decision:
            seq += 1
            quiet_before = m.quiet
            out = m.handle(ev.Decided(command, seq, sure=what == "sure"), t)
            if ev.Asked(command, seq) in out:
                assert quiet_before == 0 and (forward or command != Command.FORWARD)
                asked[seq] = command
            elif what == "unsure" and quiet_before == 0:  # a forward step, ask_forward off
                assert not forward and command == Command.FORWARD and ev.Drive(command) in out
            elif what == "unsure":
                assert ev.Drive(command) in out
                unsure.add(seq)
            effects += out
        elif what == "press":
            effects += m.handle(ev.DriveHeld(command), t) + m.handle(ev.Released("up"), t + 0.05)
        elif what == "go_on":
            effects += m.handle(ev.GoOn(seq), t)
        elif what == "fault":
            effects += m.handle(ev.FaultRaised("camera", "stale"), t) + m.handle(ev.FaultCleared("camera"), t)
        elif what == "idle":
            effects += m.handle(ev.ModeRequested(Mode.IDLE), t)
            effects += m.handle(ev.ModeRequested(Mode.AUTONOMOUS), t)
        labels = m.labels
        assert labels.begun == labels.stored + labels.dropped_total + labels.waiting
        assert (m.question is None) == (not any(w.asked for w in labels._waiting))
    for case in (e for e in effects if isinstance(e, ev.RecordCase)):
        if case.kind == "asked":
            assert case.frame_seq in asked
        elif case.kind == "approval" and case.frame_seq in asked:
            assert case.command is asked[case.frame_seq]  # "go on": the rover's own command
        elif case.kind == "approval":
            assert case.frame_seq not in unsure  # driven unasked in the quiet: nobody approved it
    assert m.questions["asked"] == len(asked)
    assert m.questions["press"] + m.questions["go on"] <= m.questions["asked"]
