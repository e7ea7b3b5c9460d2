"""What the person's coaching costs it, and coaching a rover that asks: the person looks when
asked and otherwise now and then, and answers questions as a person (docs/simulator.md).

A person who coaches a rover that does not ask watches every step: its looking time is the
whole pass. With `[learning] ask_for_help` the rover stands and asks where it is unsure, and
the person (`[sim] person_watch_every_s` > 0) no longer watches: it glances at the rover once
in that many seconds, and looks when the page beeps. A look (a glance, or a question noticed)
costs `GLANCE_S` of looking and a reaction time before any press or answer; a put-back is a
look and a press. At a glance it judges as when watching (the Teacher's noisy judgement) and
taps where the judgement differs from the step it sees; at a question it judges the scene
asked about: "go on" when its judgement agrees with the command the rover would drive, else a
tap of its judgement (the mode machine stores that as an `asked` case). With `[sim]
person_answer = "hold"` that press is made as a watcher makes one (a short turn tapped, else
held) and a held one is followed as a watcher follows the rover, every step judged and let go
when the judgement differs; the seconds it holds are looking time. A question is needed when
the rover's command differs from the noise-free rule where it stands.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from roverd.core.commands import Command
from roverd.core.remote import GoOnMessage
from roverd.sim.noise import NoiseTally
from roverd.sim.teacher import END_MARGIN_M, start_of

if TYPE_CHECKING:
    from roverd.sim.person import Person
    from roverd.sim.track import Track

GLANCE_S = 1.0  # a look: eyes up, find the rover, judge (two of a watcher's 0.5 s looks); estimated
POLL_S = 0.25  # the page's status comes this often: when a question can first be seen
ANSWERED_WAIT_S = 2.0  # the longest the person waits for the page to drop a question it answered


@dataclass
class Demonstration:
    """What the person did demonstrating (Train Vision and Training)."""

    steps: int = 0  # drive steps the rover made while the person held a button
    presses: int = 0  # buttons pressed (a held button counts once, a tap once)
    taps: int = 0  # of those, taps
    placements: int = 0


@dataclass
class CoachedPass:
    """One coaching pass: the person followed the rover driving itself and pressed."""

    direction: int
    steps: int = 0  # steps the rover made (its own and the person's)
    presses: int = 0
    taps: int = 0  # of the presses, taps
    placements: int = 0
    finished: bool = False
    # the looks and the presses against the noise-free rule (`roverd.sim.noise`)
    rule: NoiseTally = field(default_factory=NoiseTally)
    look_s: float = 0.0  # seconds the person spent looking at the rover
    seconds: float = 0.0  # how long the pass took
    asked: int = 0  # questions the rover asked that the person saw
    answered: int = 0  # of those, answered (a press or "go on")
    go_on: int = 0  # of the answers, "go on"
    asked_needed: int = 0  # questions where the rover's command differed from the noise-free rule

    @property
    def looks(self) -> int:
        """Judgements the person made."""
        return self.rule.looks

    @property
    def looks_off_rule(self) -> int:
        """Judgements (looks, not presses) that differed from the noise-free rule."""
        return self.rule.differed


def question_of(person: Person) -> tuple[Command, int] | None:
    """The question the page shows now (the command the rover would drive, its frame)."""
    q = person.status.get("question")
    if not isinstance(q, dict):
        return None
    command, frame = q.get("command"), q.get("frame")
    if not isinstance(command, str) or not isinstance(frame, int):
        return None
    return Command.from_letter(command), frame


def asking(person: Person) -> bool:
    """Whether the rover asks (the status says so) and the person relies on it."""
    questions = person.status.get("questions")
    return (person.params.watch_every_s > 0 and isinstance(questions, dict)
            and bool(questions.get("enabled")))


async def coach_when_asked(person: Person, track: Track, direction: int, max_steps: int) -> CoachedPass:
    """One coaching pass of a rover that asks for help (module docstring)."""
    p, teacher = person, person.teacher
    p.release()
    p._put_on_centreline(track, start_of(track), direction)
    p.audit.teaching = (track, direction)
    record = CoachedPass(direction)
    first, odometer, started = p.steps, p.body.rover.odometer, p.now()
    glance_at = p.now() + p.params.watch_every_s
    answered: set[int] = set()
    while p.steps - first < max_steps:
        await asyncio.sleep(POLL_S)
        pose = p.body.advance()
        s = track.progress(pose.x, pose.y, direction)
        if (p.body.rover.odometer - odometer >= track.length if track.closed
                else s >= track.length - END_MARGIN_M):  # the pass's end (the story's bookkeeping)
            record.finished = True
            break
        question = question_of(p)
        fresh = question is not None and question[1] not in answered
        if not (fresh or p.now() >= glance_at) or p.attention.away(p.now()):
            continue
        glance_at = p.now() + p.params.watch_every_s
        record.look_s += GLANCE_S
        if not track.on_track(pose.x, pose.y):  # a put-back: a look and a press
            p.release()
            p._put_on_centreline(track, s, direction)
            record.placements += 1
            continue
        judged, error = teacher.judge(track, pose, direction, p.judge_rng)
        intended = teacher.intended(track, pose, direction)
        record.rule.judged(judged, intended)
        if fresh and question is not None:
            command, frame = question
            record.asked += 1
            record.asked_needed += int(command != intended)
            record.look_s += await _react(p)
            answered.add(frame)
            if question_of(p) != question:
                continue  # it went (a fault, a stop) while the person reacted
            record.answered += 1
            if judged == command:
                record.go_on += 1
                p.send(GoOnMessage(frame=frame))  # it looked at the scene asked about
            else:
                # the rover stands where it decided: the rule there is the rule now
                close = teacher.step_judged(track, pose, direction, command)[1]
                record.rule.pressed(judged, command, intended, intended, track.progress(pose.x, pose.y, 1),
                                    close)
                await p._press(judged, error, record, tap=not p.params.answer_hold)
                if p.held is not None:
                    record.look_s += await _follow_hold(p, track, direction, odometer, record,
                                                        first + max_steps)
            await _until_gone(p, frame)
        elif p.doing is not None and judged != p.doing:  # a glance that disagrees with the step
            step_rule, close = teacher.step_judged(track, p.step_pose, direction, p.doing)
            record.look_s += await _react(p)
            record.rule.pressed(judged, p.doing, step_rule, intended, track.progress(pose.x, pose.y, 1),
                                close)
            await p._press(judged, error, record, tap=True)
    p.release()
    record.steps = p.steps - first
    record.seconds = p.now() - started
    p.audit.teaching = None
    return record


async def _follow_hold(person: Person, track: Track, direction: int, odometer: float,
                       record: CoachedPass, last_step: int) -> float:
    """Watch the rover while holding an answer's command, as a watcher does (each step judged,
    a look-away or a put-back as a watcher's), and let go when the judgement differs or the
    pass ends; the seconds watched."""
    p, started = person, person.now()
    while p.held is not None and p.steps < last_step:
        seen = await p._glance(track, direction, odometer, record)
        if seen is None:
            continue  # looked away (still holding), or put the rover back (which lets go)
        pose, done = seen
        if done:
            break
        judged, _ = p.teacher.judge(track, pose, direction, p.judge_rng)
        record.rule.judged(judged, p.teacher.intended(track, pose, direction))
        if judged != p.held:
            await p.react()
            break
    p.release()
    return p.now() - started


async def _react(person: Person) -> float:
    """A reaction time (the person looks at the rover meanwhile); its seconds."""
    before = person.now()
    await person.react()
    return person.now() - before


async def _until_gone(person: Person, frame: int) -> None:
    """Wait until the page no longer shows the question of `frame` (at most ANSWERED_WAIT_S)."""
    waited = 0.0
    while waited < ANSWERED_WAIT_S:
        question = question_of(person)
        if question is None or question[1] != frame:
            return
        await asyncio.sleep(POLL_S / 2)
        waited += POLL_S / 2
