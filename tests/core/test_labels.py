"""The press lag's invariants (roverd.core.labels), tried by hypothesis over a person's gestures
on the mode machine: one thumb (a release before each change, then the thumb's travel) and
two thumbs (a change with no release), taps shorter than a step, a dead-man expiry now and
then, a loop late for its ticks; with and without whole steps (a press drives at least one)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roverd.core import mode_events as ev
from roverd.core.commands import COMMANDS, Command
from roverd.core.mode_events import Mode
from roverd.core.modes import ModeMachine

TIMING = ev.DriveTiming(step_s=0.3, interval_s=0.5, turn_step_s=0.15)
REPEAT_S = 0.1  # the page repeats a held button every 100 ms
DECIDE_S = 0.05  # a decision's answer comes this long after it was asked for


@dataclass(frozen=True)
class Gesture:
    """One press: its command, how long it is held, then either a release and `gap_s` of the
    thumb's travel, or (`second_thumb`) the next press comes while this one is still held; a
    release is the thumb let go (`let_go`) or the dead-man's expiry."""

    command: Command
    hold_s: float
    gap_s: float
    second_thumb: bool
    let_go: bool = True


gestures = st.lists(
    st.builds(Gesture, st.sampled_from(COMMANDS), st.floats(0.02, 2.0), st.floats(0.0, 1.0),
              st.booleans(), st.sampled_from([True, True, True, False])),
    min_size=1, max_size=14,
)
LET_GO = ev.Released("up", let_go=True)
DEAD_MAN = ev.Released("hold timeout: drive repeat late")


@dataclass
class Story:
    """What the machine did with a gesture script, call by call."""

    lag: float
    calls: list[tuple[float, ev.Event | None, list[ev.Effect]]] = field(default_factory=list)

    def effects(self) -> list[ev.Effect]:
        return [e for _t, _event, effects in self.calls for e in effects]


def events_of(script: list[Gesture]) -> list[tuple[float, ev.Event]]:
    """The page's messages for the script: a press, its repeats every 100 ms, its release."""
    events: list[tuple[float, ev.Event]] = []
    t = 1.0
    for g in script:
        repeats = int(g.hold_s / REPEAT_S) + 1
        events += [(t + k * REPEAT_S, ev.DriveHeld(g.command)) for k in range(repeats)]
        t += g.hold_s
        if not g.second_thumb:
            events.append((t, LET_GO if g.let_go else DEAD_MAN))
            t += g.gap_s
    events.append((t, LET_GO))
    return events


def play(m: ModeMachine, script: list[Gesture], late: list[float], decisions: list[Command],
         fault: tuple[float, float] | None) -> Story:
    """The control loop's order: an event is handled then the machine ticks; a deadline is
    served `late[i]` after it passed, so an event may come first (the loss this guards)."""
    story = Story(m.press_lag_s)
    pending: list[tuple[float, ev.Event]] = list(events_of(script))
    if fault is not None:
        pending += [(fault[0], ev.FaultRaised("camera", "stale")),
                    (fault[1], ev.FaultCleared("camera"))]
    pending.sort(key=lambda item: item[0])
    seq, ticks = 0, 0
    end = pending[-1][0] + 10.0
    while pending or (m.next_deadline() or end) < end:
        deadline = m.next_deadline()
        served_at = None if deadline is None else deadline + late[ticks % len(late)]
        if pending and (served_at is None or pending[0][0] < served_at):
            t, event = pending.pop(0)
            story.calls.append((t, event, m.handle(event, t)))
            story.calls.append((t, None, m.tick(t)))
        else:
            assert served_at is not None
            ticks += 1
            story.calls.append((served_at, None, m.tick(served_at)))
        if any(isinstance(e, ev.RequestDecision) for e in story.calls[-1][2]):
            seq += 1
            at = story.calls[-1][0] + DECIDE_S
            pending.append((at, ev.Decided(decisions[seq % len(decisions)], seq)))
            pending.sort(key=lambda item: item[0])
    story.calls.append((end + 100.0, None, m.tick(end + 100.0)))
    return story


def check(m: ModeMachine, story: Story, kind: ev.CaseKind) -> None:
    lag = story.lag
    manual = kind == "demonstration"  # Training (else coached Autonomous)
    labels = m.labels
    effects = story.effects()
    drives = [e for e in effects if isinstance(e, ev.Drive)]
    cases = [e for e in effects if isinstance(e, ev.RecordCase)]
    # 1: every step begun ends as exactly one of stored or dropped (and nothing waits at the end)
    assert labels.waiting == 0 and m.next_deadline() is None
    assert labels.begun == len(drives)
    assert labels.begun == len(cases) + labels.dropped_total == labels.stored + labels.dropped_total
    tags = [e.tag for e in effects if isinstance(e, ev.KeepFrame)]
    stored_tags = [c.frame_tag for c in cases if c.frame_tag is not None]
    stored_seqs = [c.frame_seq for c in cases if c.frame_seq is not None]
    assert len(stored_tags) == len(set(stored_tags)) and set(stored_tags) <= set(tags)
    assert len(stored_seqs) == len(set(stored_seqs))
    # what each kept frame's and each decision's step drove, and when it began
    began: dict[tuple[str, int], tuple[Command, float]] = {}
    for t, event, out in story.calls:
        drove = [e.command for e in out if isinstance(e, ev.Drive)]
        for e in out:
            if isinstance(e, ev.KeepFrame):
                began["tag", e.tag] = (drove[-1], t)
        if isinstance(event, ev.Decided) and drove and event.frame_seq is not None:
            began["seq", event.frame_seq] = (drove[-1], t)
    for t, event, out in story.calls:
        for case in (e for e in out if isinstance(e, ev.RecordCase)):
            if case.frame_tag is None and case.frame_seq is None:
                # 2: a press's own step (or any step, with no lag): stored as it begins, as driven
                assert ev.Drive(case.command) in out, (t, out)
                continue
            key = ("tag", case.frame_tag) if case.frame_tag is not None else ("seq", case.frame_seq)
            command, at = began[key]  # type: ignore[index]
            if case.command is not command or (case.kind == "correction" and key[0] == "seq"):
                # 3: relabelled only by a press begun within the lag after the step
                assert isinstance(event, ev.DriveHeld) and event.command is case.command
                assert t < at + lag, (t, at, case)
            else:
                assert t >= at + lag or case.kind == "approval"  # waited its lag out
    # a repeat not stored was let go (or cut short) within its lag, never lost to a change or a tick
    ends = (ev.Released, ev.FaultRaised, ev.ModeRequested)
    let_go = 0
    for tag in set(tags) - set(stored_tags):
        _command, at = began["tag", tag]
        end = next((t, event) for t, event, _out in story.calls if t >= at and isinstance(event, ends))
        assert end[0] < at + lag, (tag, at, end)
        let_go += isinstance(end[1], ev.Released)
    assert labels.dropped["repeat"] == let_go  # a release drops the hold's repeats, nothing else
    # 2 and 5: a press's first step stores its case in the call that began it; a press that
    # stored no case said so, once
    # With whole steps a press let go of before its first step began owes that step (`owed`):
    # it begins when due, unless another press, a stop path or a fault comes first.
    untaught = 0
    held: Command | None = None
    owed: Command | None = None
    stepped = relabelled = owed_relabelled = False
    faulted = False
    for _t, event, out in story.calls:
        at_press = isinstance(event, ev.DriveHeld) and event.command is not held
        first = [e.command for e in out if isinstance(e, ev.Drive)]
        if owed is not None and (first or at_press or isinstance(event, ev.FaultRaised | ev.Released
                                                                    | ev.ModeRequested)):
            if first and not at_press:  # the owed step began: it stored its case as driven
                assert first[0] is owed and ev.RecordCase(owed, kind) in out, out
            else:  # a new press, a stop path or a fault came first
                untaught += not owed_relabelled
            owed = None
        if at_press or isinstance(event, (ev.Released, ev.ModeRequested)):
            if (m.whole_step and manual and isinstance(event, ev.Released) and event.let_go
                    and not faulted and held is not None and not stepped):
                owed, owed_relabelled = held, relabelled  # let go of before its step: owed
            else:
                untaught += held is not None and not (stepped or relabelled)
            held, stepped, relabelled = None, False, False
        if isinstance(event, ev.FaultRaised | ev.FaultCleared):
            faulted = isinstance(event, ev.FaultRaised)
        if at_press:
            assert isinstance(event, ev.DriveHeld)
            held = event.command
            relabelled = any(isinstance(e, ev.RecordCase) and e.command is held
                             and (e.frame_tag, e.frame_seq) != (None, None) for e in out)
        if held is not None and first and not stepped:
            stepped = True
            assert first[0] is held
            if not (at_press and relabelled):  # (else its press labelled a decision's frame)
                assert ev.RecordCase(held, kind) in out, out
    said = [e for e in effects if isinstance(e, ev.Untaught)]
    assert len(said) == untaught == sum(labels.untaught.values())
    if manual:
        check_stops(story, m.whole_step)


def check_stops(story: Story, whole_step: bool) -> None:
    """A release in a manual mode stops the step under way at once; with whole steps a let-go
    while the step under way is its press's first (and no fault) lets that step end on time."""
    running_until: float | None = None  # the step under way ends then
    first_step = pending_first = faulted = False
    pressed: Command | None = None
    for t, event, out in story.calls:
        if isinstance(event, ev.Released) and running_until is not None and t < running_until:
            keeps = whole_step and event.let_go and not faulted and first_step and pressed is not None
            assert any(isinstance(e, ev.StopMotors) for e in out) is not keeps, (t, event, out)
        if isinstance(event, ev.FaultRaised | ev.FaultCleared):
            faulted = isinstance(event, ev.FaultRaised)
        if isinstance(event, ev.DriveHeld) and event.command is not pressed:
            pressed, pending_first = event.command, True
        elif isinstance(event, ev.Released):
            pressed = None
        for e in out:
            if isinstance(e, ev.Drive):
                running_until = t + TIMING.duration(e.command)
                first_step, pending_first = pending_first, False
            elif isinstance(e, ev.StopMotors):
                running_until = None


lags = st.sampled_from([0.0, 0.3, 0.6, 0.9])
lateness = st.lists(st.sampled_from([0.0, 0.0, 0.02, 0.3, 0.7]), min_size=1, max_size=8)
faults = st.none() | st.tuples(st.floats(1.0, 6.0), st.floats(0.05, 1.5)).map(lambda f: (f[0], f[0] + f[1]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gestures, lags, lateness, faults, st.booleans())
def test_training_labels_keep_their_invariants(
    script: list[Gesture], lag: float, late: list[float], fault: tuple[float, float] | None,
    whole_step: bool,
) -> None:
    m = ModeMachine(TIMING, press_lag_s=lag, whole_step=whole_step)
    m.handle(ev.ModeRequested(Mode.TRAINING), 0.0)
    check(m, play(m, script, late, [Command.FORWARD], fault), "demonstration")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gestures, lags, lateness, st.lists(st.sampled_from(COMMANDS), min_size=1, max_size=5),
       st.sampled_from([0.0, 30.0]), st.booleans())
def test_coaching_labels_keep_their_invariants(
    script: list[Gesture], lag: float, late: list[float], decisions: list[Command], window: float,
    whole_step: bool,
) -> None:
    m = ModeMachine(TIMING, press_lag_s=lag, has_controller=True, coaching=True,
                    approval_window_s=window, whole_step=whole_step)
    m.handle(ev.ModeRequested(Mode.AUTONOMOUS), 0.0)
    story = play(m, script, late, decisions, None)
    # the story's end: back to Idle, as a person does (the rover would decide on for ever)
    story.calls.append((10_000.0, None, m.handle(ev.ModeRequested(Mode.IDLE), 10_000.0)))
    check(m, story, "correction")


def test_the_checks_catch_a_lost_case() -> None:
    """The checks can fail: a case dropped without a count breaks invariant 1."""
    m = ModeMachine(TIMING, press_lag_s=0.6)
    m.handle(ev.ModeRequested(Mode.TRAINING), 0.0)
    story = play(m, [Gesture(Command.LEFT, 1.2, 0.3, False)], [0.0], [Command.FORWARD], None)
    m.labels.dropped["repeat"] -= 1  # as if a repeat had gone uncounted
    try:
        check(m, story, "demonstration")
    except AssertionError:
        return
    raise AssertionError("the checks missed a lost case")
