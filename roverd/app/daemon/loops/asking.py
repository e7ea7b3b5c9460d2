"""Asking for help in the daemon: how sure each decision is, the question the status carries,
and what the log says of it (the rule itself is the mode machine's, roverd.core.modes)."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import numpy.typing as npt

from roverd.app.daemon.shared import Daemon
from roverd.core import mode_events
from roverd.core.confidence import Assessment, Judge
from roverd.core.controller import Controller

VALUES_KEPT = 8  # the region values of the newest decisions, by frame (for `case_stored`)


class Asking:
    """The daemon's side of the questions: judging each decision, and the question's state."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.asked_at: float | None = None  # when the question waiting now was asked
        self.answer_s: list[float] = []  # how long each answered question waited
        self._judge: Judge | None = None
        self._values: OrderedDict[int, npt.NDArray[np.float32]] = OrderedDict()

    def judge(self, controller: Controller) -> Judge:
        """What the next decision is judged with: the controller, the lineage's best few (only
        when `[learning] ask_signal` reads their vote), the cases' region values (only when
        they fit this controller) and the road ahead (when the decider reads it)."""
        s = self.daemon.state
        familiar = s.familiar if s.familiar is not None and s.familiar.matches(controller) else None
        judge = self.daemon.config.learning.judge(controller, s.voters, familiar)
        kept = self._judge
        if (kept is not None and kept.controller is controller and kept.voters is judge.voters
                and kept.familiar is familiar):
            return kept  # its road models kept
        self._judge = judge
        return judge

    def decided(self, assessment: Assessment, command: int, seq: int) -> bool:
        """The decision for `command` on frame `seq` judged: shown in the status; whether sure."""
        learning = self.daemon.config.learning
        confidence = assessment.confidence(command)
        self.daemon.state.confidence = confidence
        self._values[seq] = assessment.values
        while len(self._values) > VALUES_KEPT:
            self._values.popitem(last=False)
        return confidence.sure(learning.ask_signal, learning.ask_threshold)

    def case_stored(self, frame_seq: int | None, kind: mode_events.CaseKind) -> None:
        """A case of a decision's frame was stored: the frame is no longer new to the cases
        (until the next controller brings the worker's values, which hold it too)."""
        s = self.daemon.state
        values = self._values.get(frame_seq) if frame_seq is not None else None
        if values is not None and s.familiar is not None and kind in ("asked", "correction", "approval"):
            s.familiar = s.familiar.with_case(values)

    def effect(self, effect: mode_events.Asked | mode_events.Answered) -> None:
        """Log the question and its answer; time it."""
        d = self.daemon
        now = d.clock.now()
        if isinstance(effect, mode_events.Asked):
            self.asked_at = now
            c = d.state.confidence
            d.log("asked", command=effect.command.letter, frame=effect.frame_seq,
                  signal=d.config.learning.ask_signal,
                  value=c.value(d.config.learning.ask_signal) if c is not None else None,
                  total=d.machine.questions["asked"])
            # the page shows the question and a BLE box lights its lamp, both from the status
            return
        waited = now - self.asked_at if self.asked_at is not None else 0.0
        self.answer_s.append(waited)
        self.asked_at = None
        d.log("answered", how=effect.how, seen=effect.seen, waited_s=round(waited, 3))

    def status(self) -> dict[str, object]:
        """The status's `confidence` and `question` (None while nothing is asked)."""
        d = self.daemon
        learning = d.config.learning
        c = d.state.confidence
        question = d.machine.question  # (a question dropped unanswered: the next Asked restarts the time)
        return {
            "confidence": c.as_status(learning.ask_signal, learning.ask_threshold) if c is not None else None,
            "question": None if question is None else {
                "command": question[0].letter, "frame": question[1],
                "waiting_s": round(d.clock.now() - self.asked_at, 1) if self.asked_at is not None else 0.0,
            },
            "questions": {"enabled": d.machine.ask_for_help, **d.machine.questions},
        }
