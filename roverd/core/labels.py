"""The press lag's labels: which command each teaching step's case takes, when, and what is dropped; pure.

A press reacts to what the person saw a reaction time (`press_lag_s`) before it, but a press
is also what the person chose at that moment. So the lag relabels only what the person did
not choose when it happened:

- **A deliberate press keeps its command.** The first step of a press (a tap, or the start
  of a hold) stores its case at once, with the press's command, and no later press changes
  it. (In coaching, a press that relabelled a decision's frame and takes that step over at
  once stores no second case for the same scene: its first step is dropped as `duplicate`.)
- **A hold's repeats wait the lag.** Each further step of the hold keeps its frame
  (`KeepFrame`) and stores its case once `press_lag_s` passed with no change. A change of the
  command held (a second thumb, no release between) relabels the repeats begun within the
  lag with the new command; letting go drops them (`repeat`): the person no longer wanted
  them. A stop, a fault, a mode change or the end of watching drops them (`interrupted`).
- **The rover's own steps** (a decision in coaching) wait too: a press within the lag after
  a decision relabels it as a correction on its decision's frame; a pending approval (due at
  its `commit_at`) that a press came before, later than the lag, is dropped (`objected`); a
  decision that is no approval and no press relabelled is dropped (`unapproved`); an undo
  drops what waits (`undone`).
- **A question** (the rover stands and asks, `ask`) waits, with no deadline, for its answer:
  a press stores it as `asked` with the press's command (and the press's own first step is
  then a `duplicate`); "go on" (`go_on`) stores it as an approval of the rover's command if
  the person saw its frame, else drops it (`unseen`); a stop, a fault, a mode change or the
  end of watching drops it (`interrupted`).
With no lag (the thesis) every held step stores its case as it begins.

Invariants (tests/core/test_labels.py tries them with hypothesis):
1. Every step begun ends as exactly one of: stored with a label (one `RecordCase`, never two)
   or dropped and counted under one reason; until then it waits (`waiting`), never longer
   than the lag, or for an approval its `commit_at`, or for a question its answer. (The
   control loop then stores each `RecordCase` or refuses it and counts the refusal.)
   `begun == stored + dropped + waiting`.
2. A press's first step is stored with the press's command in the same call that began it
   (or dropped as `duplicate` when its press labelled a decision's frame).
3. A case stored with another command than its step drove is a repeat or a decision
   relabelled by a press begun less than `press_lag_s` after the step.
4. Nothing depends on whether `settle(now)` ran before another call at `now`: every call
   first settles what is due (a case is never lost to an event served before a tick).
5. Every press that stores no case with its command ends with one `Untaught`, saying why.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from roverd.core.commands import Command
from roverd.core.mode_events import CaseKind, Effect, KeepFrame, RecordCase, Untaught, UntaughtReason
from roverd.errors import InputError

DropReason = Literal["repeat", "interrupted", "objected", "unapproved", "undone", "duplicate", "unseen"]
DROP_REASONS: tuple[DropReason, ...] = ("repeat", "interrupted", "objected", "unapproved", "undone",
                                        "duplicate", "unseen")
UNTAUGHT_REASONS: tuple[UntaughtReason, ...] = ("no step", "refused")


@dataclass(slots=True)
class _Waiting:
    """A step whose case waits: a hold's repeat, or a decision of the rover's."""

    at: float  # when the step began: its frame was taken then
    commit_at: float | None  # stored then if nothing changed it; None: only a press makes it a case
    command: Command
    kind: CaseKind
    rover: bool  # a decision of the rover's (else a hold's repeat)
    frame_seq: int | None = None  # a decision's frame
    frame_tag: int | None = None  # a frame kept for it (KeepFrame)
    asked: bool = False  # a question: it waits for its answer, however long

    def case(self, command: Command, kind: CaseKind) -> RecordCase:
        return RecordCase(command, kind, self.frame_seq, self.frame_tag)


@dataclass(slots=True)
class _Press:
    """The press held now: what it began and taught so far."""

    command: Command
    refused: bool  # refused when pressed (a fault): it drives only once the fault clears
    steps: int = 0  # steps begun since it was pressed
    relabelled: int = 0  # cases of earlier steps it labelled with its command


class Labeller:
    """The labels of one rover's teaching steps (module docstring); every method takes `now`."""

    def __init__(self, press_lag_s: float) -> None:
        if press_lag_s < 0:
            raise InputError(f"press_lag_s {press_lag_s}: must be >= 0")
        self.press_lag_s = press_lag_s
        self._waiting: list[_Waiting] = []  # oldest first
        self._press: _Press | None = None
        self._tags = 0  # frames kept so far (KeepFrame tags)
        self.begun = 0  # teaching steps begun
        self.stored = 0  # cases stored (RecordCase returned)
        self.relabelled = 0  # of those, stored with another command than their step drove
        self.dropped: dict[DropReason, int] = dict.fromkeys(DROP_REASONS, 0)
        self.untaught: dict[UntaughtReason, int] = dict.fromkeys(UNTAUGHT_REASONS, 0)
        self.latest_untaught: Untaught | None = None

    # ------------------------------------------------------------------ queries

    @property
    def waiting(self) -> int:
        """Steps whose case waits for the lag or an approval's time."""
        return len(self._waiting)

    @property
    def dropped_total(self) -> int:
        """Steps dropped, whatever the reason."""
        return sum(self.dropped.values())

    def next_deadline(self) -> float | None:
        """When `settle` next has something to do (None: nothing waits)."""
        times = [self._due_at(w) for w in self._waiting if not w.asked]
        return min(times) if times else None

    # ------------------------------------------------------------------ inputs

    def settle(self, now: float) -> list[Effect]:
        """Store what waited its time out with no change; drop the decisions nobody approved."""
        effects: list[Effect] = []
        kept = []
        for w in self._waiting:
            if w.asked or now < self._due_at(w):
                kept.append(w)
            elif w.commit_at is not None:
                effects.append(self._store(w.case(w.command, w.kind)))
            else:
                self.dropped["unapproved"] += 1
        self._waiting = kept
        return effects

    def press(self, command: Command, now: float, kind: CaseKind, *, refused: bool = False) -> list[Effect]:
        """A press of `command` (or a change of the command held): the earlier press ends; the
        repeats and decisions begun within the lag take `command` as `kind`; an older pending
        approval is dropped (the person objected before it counted)."""
        effects = self.settle(now)
        effects.extend(self._end_press())
        self._press = press = _Press(command, refused)
        for w in self._waiting:
            if w.asked or now < w.at + self.press_lag_s:  # (as settle() compares: one rounding)
                effects.append(self._store(w.case(command, "asked" if w.asked else kind)))
                self.relabelled += w.command is not command
                press.relabelled += 1
            else:
                self.dropped["objected"] += 1
        self._waiting.clear()
        return effects

    def held_step(self, now: float, kind: CaseKind, *, at_press: bool = False) -> list[Effect]:
        """A step of the press held begins (`at_press`: at the press itself)."""
        press = self._press
        if press is None:
            raise InputError("labels: a held step with no press; call press() first")
        effects = self.settle(now)
        self.begun += 1
        first = press.steps == 0
        press.steps += 1
        if first and at_press and press.relabelled:
            self.dropped["duplicate"] += 1
        elif first or self.press_lag_s <= 0:
            effects.append(self._store(RecordCase(press.command, kind)))
        else:
            self._tags += 1
            self._waiting.append(_Waiting(now, now + self.press_lag_s, press.command, kind, rover=False,
                                          frame_tag=self._tags))
            effects.append(KeepFrame(self._tags))
        return effects

    def rover_step(self, command: Command, now: float, frame_seq: int | None,
                   commit_at: float | None) -> list[Effect]:
        """A step the rover decided begins: an approval at `commit_at` unless a press comes
        first (None: no approval; only a press within the lag makes it a case)."""
        effects = self.settle(now)
        self.begun += 1
        self._waiting.append(_Waiting(now, commit_at, command, "approval", rover=True, frame_seq=frame_seq))
        return effects

    def ask(self, command: Command, now: float, frame_seq: int | None) -> list[Effect]:
        """The rover stands and asks about its decision `command` on frame `frame_seq`."""
        effects = self.settle(now)
        self.begun += 1
        self._waiting.append(_Waiting(now, None, command, "asked", rover=True, frame_seq=frame_seq,
                                      asked=True))
        return effects

    def go_on(self, now: float, *, seen: bool) -> list[Effect]:
        """"Go on": the question's decision is an approval if the person saw its frame."""
        effects = self.settle(now)
        for w in [w for w in self._waiting if w.asked]:
            self._waiting.remove(w)
            if seen:
                effects.append(self._store(w.case(w.command, "approval")))
            else:
                self.dropped["unseen"] += 1
        return effects

    def release(self, now: float) -> list[Effect]:
        """Nothing is held any more: the press ends and its repeats within the lag are dropped."""
        effects = self.settle(now)
        kept = [w for w in self._waiting if w.rover]
        self.dropped["repeat"] += len(self._waiting) - len(kept)
        self._waiting = kept
        effects.extend(self._end_press())
        return effects

    def interrupt(self, now: float, *, ends_press: bool) -> list[Effect]:
        """A stop, a fault, a mode change or the end of watching: what waits is dropped (nobody
        had the chance to object to it); `ends_press` when the press is over too."""
        effects = self.settle(now)
        self.dropped["interrupted"] += len(self._waiting)
        self._waiting.clear()
        if ends_press:
            effects.extend(self._end_press())
        return effects

    def undo(self, now: float) -> list[Effect]:
        """An undo of the last moments: what waits is of them, so it is dropped."""
        effects = self.settle(now)
        self.dropped["undone"] += len(self._waiting)
        self._waiting.clear()
        return effects

    # ------------------------------------------------------------------ inside

    def _due_at(self, w: _Waiting) -> float:
        return w.commit_at if w.commit_at is not None else w.at + self.press_lag_s

    def _store(self, case: RecordCase) -> RecordCase:
        self.stored += 1
        return case

    def _end_press(self) -> list[Effect]:
        press, self._press = self._press, None
        if press is None or press.steps or press.relabelled:
            return []
        reason: UntaughtReason = "refused" if press.refused else "no step"
        self.untaught[reason] += 1
        self.latest_untaught = Untaught(press.command, reason)
        return [self.latest_untaught]
