"""The operator as a person: a phone client with a reaction time, an attention span and the
Teacher's noisy judgement, driving the daemon through its remote hub.

The person is a `RemoteChannel` (roverd/ports.py) run by the daemon's `Runtime` like the phone
page: it claims the wheel, pings every 0.25 s while it is there (so it watches Autonomous),
holds a button by repeating `drive` every 100 ms (the page's repeat) and releases it. Its eyes
are the simulated chassis (`SimBody`): it sees the true pose, and each step the rover begins
(`SimBody.on_command`); its hands pick the rover up and put it down.

What it does with them (docs/simulator.md, "The operator as a person"):
- It judges a scene when a step begins, or `look_s` after its last look when nothing
  happens; the judgement is the Teacher's (look-ahead, dead band, slowly drifting
  misjudgement, a wrong button now and then).
- Acting on a judgement takes a reaction time drawn per press from an ex-Gaussian (the
  shape of human choice reaction times), scaled to the mean `reaction_s`; 0 acts at once.
  Meanwhile the world goes on; one reaction at a time.
- A press lasts as long as the judgement says so: the button is held over the following
  steps until a judgement says otherwise.
- It looks away now and then (a Poisson process, `lookaway_per_min`, exponential durations
  of mean `lookaway_s`): no judgement, no put-back, the button stays as it was.
- Demonstrating (Train Vision, Training) it always holds its judgement. Coaching
  (Autonomous) it presses only when its judgement differs from the step the rover began
  (the rover's own step is driven first), and lets go when a judgement no longer agrees
  with its press. On a test lap it only watches (pings) and puts the rover back where the
  protocol says.
- When the rover leaves the felt it lets go, picks it up and puts it back on the centreline.

Every random draw comes from generators seeded by the caller, one each for judgement,
reactions, attention and the hand, so changing one parameter does not reshuffle the others.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from roverd.core.commands import Command
from roverd.core.remote import (
    ClientMessage,
    DriveMessage,
    ModeMessage,
    ModeName,
    PingMessage,
    ReleaseMessage,
    ServerMessage,
)
from roverd.errors import InputError
from roverd.ports import RemoteHub
from roverd.sim.course import CornerFailed, CornerPassed, Course, Direction, LapJudge, LapResult
from roverd.sim.devices import SimBody, SimCamera
from roverd.sim.settings import SimConfig
from roverd.sim.teacher import END_MARGIN_M, Teacher, start_of
from roverd.sim.track import Pose, Track, wrap_angle

CLIENT = "person"
PING_S = 0.25  # the page pings this often while it is shown (roverd/web/app.js)
REPEAT_S = 0.1  # and repeats a held button this often
# The shape of a choice reaction time: ex-Gaussian (a Gaussian plus an exponential tail),
# mu 0.40 s, sigma 0.05 s, tau 0.15 s, so a mean of 0.55 s with most presses in 0.4-0.75 s
# (docs/simulator.md gives the sources). `reaction_s` scales all three to another mean.
REACTION_MU_S = 0.40
REACTION_SIGMA_S = 0.05
REACTION_TAU_S = 0.15
REACTION_MEAN_S = REACTION_MU_S + REACTION_TAU_S
FRAME_TRUTH_KEPT = 256  # frames the label audit remembers (a case refers to one seconds old)


@dataclass(frozen=True)
class PersonParams:
    """How fast the person reacts, how often and how long it looks away, how often it looks."""

    reaction_s: float = REACTION_MEAN_S
    lookaway_per_min: float = 1.0
    lookaway_s: float = 1.0
    look_s: float = 0.5  # with nothing happening, it looks again this long after its last look
    placement_noise_m: float = 0.02
    placement_noise_deg: float = 4.0

    def __post_init__(self) -> None:
        for name in ("reaction_s", "lookaway_per_min", "lookaway_s", "placement_noise_m",
                     "placement_noise_deg"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise InputError(f"person {name} {value}: must be a finite number >= 0")
        if not self.look_s > 0:
            raise InputError(f"person look_s {self.look_s}: must be > 0")

    @classmethod
    def from_config(cls, config: SimConfig, look_s: float = 0.5) -> PersonParams:
        return cls(config.person_reaction_s, config.person_lookaway_per_min,
                   config.person_lookaway_s, look_s, config.placement_noise_m,
                   config.placement_noise_deg)


def reaction_time(rng: np.random.Generator, mean_s: float) -> float:
    """One choice reaction time in seconds: the ex-Gaussian above scaled to mean `mean_s`
    (0: none; the generator is still drawn from, so the other draws do not shift)."""
    draw = float(rng.normal(REACTION_MU_S, REACTION_SIGMA_S)) + float(rng.exponential(REACTION_TAU_S))
    return max(0.0, draw * mean_s / REACTION_MEAN_S)


class Attention:
    """When the person looks away: a Poisson process of look-aways, each of exponential length."""

    def __init__(self, per_min: float, mean_s: float, rng: np.random.Generator) -> None:
        self.rate = per_min / 60.0
        self.mean_s = mean_s
        self.rng = rng
        self._start: float | None = None
        self._end = 0.0
        self.lookaways = 0

    def away(self, t: float) -> bool:
        """Whether the person looks away at time `t` (times asked must not decrease)."""
        if self.rate <= 0 or self.mean_s <= 0:
            return False
        if self._start is None:
            self._draw(t)
        while self._start is not None and t >= self._end:
            self._draw(self._end)
        assert self._start is not None
        return self._start <= t

    def _draw(self, after: float) -> None:
        self._start = after + float(self.rng.exponential(1.0 / self.rate))
        self._end = self._start + float(self.rng.exponential(self.mean_s))
        self.lookaways += 1


@dataclass
class Demonstration:
    """What the person did demonstrating (Train Vision and Training)."""

    steps: int = 0  # drive steps the rover made while the person held a button
    presses: int = 0  # buttons pressed (a held button counts once)
    placements: int = 0


@dataclass
class CoachedPass:
    """One coaching pass: the person followed the rover driving itself and pressed."""

    direction: int
    steps: int = 0  # steps the rover made (its own and the person's)
    looks: int = 0  # judgements the person made
    presses: int = 0
    # Judgements that differed from the noise-free rule: the presses a rover driving exactly
    # the operator's rule would still get (the floor of the presses).
    noise_presses: int = 0
    placements: int = 0
    finished: bool = False


class Person:
    """The operator with the phone: judgement, reaction time, attention, hands (module docstring)."""

    def __init__(
        self,
        sim: SimConfig,
        body: SimBody,
        camera: SimCamera,
        commands: Mapping[tuple[int, int], Command],
        seed: np.random.SeedSequence | int,
        *,
        params: PersonParams | None = None,
        teacher: Teacher | None = None,
    ) -> None:
        """`commands`: the wheel speeds of each drive command (how the person tells what the
        rover is doing); `seed`: the person's random generators are spawned from it."""
        self.params = params if params is not None else PersonParams.from_config(sim)
        self.teacher = teacher if teacher is not None else Teacher(sim)
        self.body = body
        self.camera = camera
        self.commands = dict(commands)
        sequence = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        judge, react, attend, hand = (np.random.default_rng(s) for s in sequence.spawn(4))
        self.judge_rng, self.react_rng, self.hand_rng = judge, react, hand
        self.attention = Attention(self.params.lookaway_per_min, self.params.lookaway_s, attend)
        self.hub: RemoteHub | None = None
        self.connected = asyncio.Event()
        self.errors: list[ServerMessage] = []
        self.status: dict[str, object] = {}
        self.held: Command | None = None
        self.steps = 0  # steps the rover began, seen by the person
        self.doing: Command | None = None  # the command of the step begun last
        self.step_pose: Pose | None = None  # the rover's pose when that step began
        self.reactions: list[float] = []
        self._stepped = asyncio.Event()
        self._repeat: asyncio.Task[None] | None = None
        self._demo: tuple[Track, int, float] | None = None  # track, direction, pass start odometer
        # The label audit: what the noise-free rule says at each frame captured while the
        # person teaches (the track and direction it teaches on), by frame sequence number.
        self._teaching: tuple[Track, int] | None = None
        self.frame_truth: dict[int, Command] = {}
        body.on_command.append(self._seen)
        camera.on_capture.append(self._framed)

    # ------------------------------------------------------------------ the phone

    async def run(self, hub: RemoteHub) -> None:
        """The page is open: claim the wheel and ping until the runtime ends."""
        self.hub = hub
        hub.connect(CLIENT, self._deliver, claim=True)
        self.connected.set()
        try:
            for i in itertools.count(1):
                self.send(PingMessage(id=i))
                await asyncio.sleep(PING_S)
        finally:
            self.connected.clear()
            if self._repeat is not None:
                self._repeat.cancel()

    def _deliver(self, message: ServerMessage) -> None:
        if message.type == "error":
            self.errors.append(message)

    def publish_status(self, status: dict[str, object]) -> None:
        self.status = status

    def publish_frame(self, jpeg: bytes) -> None:
        """The person watches the rover, not the video."""

    def send(self, message: ClientMessage) -> None:
        """One message from the phone, now."""
        if self.hub is None:
            raise InputError("the person's phone is not connected: run the runtime with it as a remote")
        self.hub.receive(CLIENT, message)

    def mode(self, name: ModeName) -> None:
        """Tap a mode button."""
        self.release()
        self.send(ModeMessage(mode=name))

    def hold(self, command: Command) -> None:
        """Press and hold `command` (the page repeats it every REPEAT_S until released)."""
        if self.held == command:
            return
        if self._repeat is not None:
            self._repeat.cancel()
        self.held = command
        self._repeat = asyncio.get_running_loop().create_task(self._repeating(command), name="person-hold")

    async def _repeating(self, command: Command) -> None:
        while True:
            self.send(DriveMessage(command=command.letter))
            await asyncio.sleep(REPEAT_S)

    def release(self) -> None:
        """Let go of the button held, if any."""
        if self.held is None:
            return
        if self._repeat is not None:
            self._repeat.cancel()
            self._repeat = None
        self.held = None
        self.send(ReleaseMessage())

    # ------------------------------------------------------------------ eyes and hands

    def _framed(self, seq: int, pose: Pose) -> None:
        if self._teaching is None:
            return
        track, direction = self._teaching
        self.frame_truth[seq] = self.teacher.intended(track, pose, direction)
        if len(self.frame_truth) > FRAME_TRUTH_KEPT:
            del self.frame_truth[next(iter(self.frame_truth))]

    def _seen(self, before: Pose, left: float, right: float) -> None:
        self.steps += 1
        self.doing = self.commands.get((int(left), int(right)))
        self.step_pose = before
        self._stepped.set()

    async def _next_look(self, timeout: float) -> bool:
        """Wait for the next step the rover begins, at most `timeout`; True if one began."""
        seen = self.steps
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while self.steps == seen:
            self._stepped.clear()
            remaining = deadline - loop.time()
            if remaining <= 0:
                return False
            try:
                async with asyncio.timeout(remaining):
                    await self._stepped.wait()
            except TimeoutError:
                return self.steps != seen
        return True

    async def react(self) -> None:
        """The time between seeing and pressing."""
        seconds = reaction_time(self.react_rng, self.params.reaction_s)
        self.reactions.append(seconds)
        if seconds > 0:
            await asyncio.sleep(seconds)

    def put_down(self, pose: Pose) -> Pose:
        """Put the rover down by hand at `pose`, up to the placement noise; where it stands."""
        p = self.params
        dx, dy = self.hand_rng.normal(0.0, p.placement_noise_m, 2)
        dh = math.radians(float(self.hand_rng.normal(0.0, p.placement_noise_deg)))
        placed = Pose(pose.x + float(dx), pose.y + float(dy), wrap_angle(pose.heading + dh))
        self._place(placed)
        return placed

    def _place(self, pose: Pose) -> None:
        self.body.place(pose)
        self.camera.renderer.reset()
        self.doing = None

    def _put_on_centreline(self, track: Track, s: float, direction: int) -> None:
        self._place(self.teacher.placement(track, s, direction, self.hand_rng))

    def now(self) -> float:
        return asyncio.get_running_loop().time()

    async def _glance(
        self, track: Track, direction: int, pass_start: float, record: Demonstration | CoachedPass
    ) -> tuple[Pose, bool] | None:
        """The next look at the rover on a pass of `track` begun at odometer `pass_start`:
        None when the person looked away, or found the rover off the felt and put it back on
        the centreline (counted in `record`); else its pose and whether the pass is done."""
        await self._next_look(self.params.look_s)
        if self.attention.away(self.now()):
            return None
        pose = self.body.advance()
        s = track.progress(pose.x, pose.y, direction)
        if not track.on_track(pose.x, pose.y):
            self.release()
            self._put_on_centreline(track, s, direction)
            record.placements += 1
            return None
        done = (self.body.rover.odometer - pass_start >= track.length if track.closed
                else s >= track.length - END_MARGIN_M)
        return pose, done

    # ------------------------------------------------------------------ demonstrating

    async def demonstrate(
        self, track: Track, until: Callable[[], bool], max_steps: int, record: Demonstration
    ) -> None:
        """Drive passes of `track` holding the judged command, until `until()` is true; the
        passes go on from where the last call left them (Train Vision, then Training)."""
        teacher = self.teacher
        if self._demo is None or self._demo[0] is not track:
            self._put_on_centreline(track, start_of(track), 1)
            self._demo = (track, 1, self.body.rover.odometer)
        self._teaching = (track, self._demo[1])
        first = self.steps
        while not until():
            if self.steps - first >= max_steps:
                self.release()
                raise InputError(
                    f"the demonstration took {max_steps} drive steps and is not done; raise "
                    "sim.teacher_max_steps")
            _track, direction, pass_start = self._demo
            seen = await self._glance(track, direction, pass_start, record)
            if seen is None:
                continue
            pose, done = seen
            if done:  # the end of the felt: turn it round for another pass
                self.release()
                direction = -direction
                self._put_on_centreline(track, start_of(track), direction)
                self._demo = (track, direction, self.body.rover.odometer)
                self._teaching = (track, direction)
                continue
            judged = teacher.decide(track, pose, direction, self.judge_rng)
            if judged != self.held:
                await self.react()
                if until():
                    break
                self.hold(judged)
                record.presses += 1
        self.release()
        record.steps += self.steps - first
        self._teaching = None

    # ------------------------------------------------------------------ coaching

    async def coach_pass(self, track: Track, direction: int, max_steps: int) -> CoachedPass:
        """Follow the rover driving itself over one pass of `track` and press where the
        judgement differs from what it does (module docstring)."""
        teacher = self.teacher
        self.release()
        self._put_on_centreline(track, start_of(track), direction)
        self._teaching = (track, direction)
        record = CoachedPass(direction)
        first, odometer = self.steps, self.body.rover.odometer
        while self.steps - first < max_steps:
            seen = await self._glance(track, direction, odometer, record)
            if seen is None:
                continue
            pose, record.finished = seen
            if record.finished:
                break
            judged = teacher.decide(track, pose, direction, self.judge_rng)
            record.looks += 1
            record.noise_presses += int(judged != teacher.intended(track, pose, direction))
            if self.held is None:
                wanted = None if judged == self.doing or self.doing is None else judged
            else:
                wanted = self.held if judged == self.held else None
            if wanted != self.held:
                await self.react()
                if wanted is None:
                    self.release()
                else:
                    self.hold(wanted)
                    record.presses += 1
        self.release()
        record.steps = self.steps - first
        self._teaching = None
        return record

    # ------------------------------------------------------------------ the test protocol

    async def test_lap(
        self, course: Course, direction: Direction, max_decisions: int, decision_s: float
    ) -> LapResult:
        """One lap of the test protocol (roverd.sim.course) with the rover in Autonomous: the
        pose after each decision is judged when the next step begins (or `2 * decision_s`
        passed without one); after a failed corner the person puts the rover down where the
        protocol says. The phone stays connected and never presses."""
        self.release()
        judge = LapJudge(course, direction, max_decisions=max_decisions)
        pose = self.put_down(judge.start_pose)
        judge.rebase(pose)
        path: list[list[tuple[float, float]]] = [[(pose.x, pose.y)]]
        fresh = True  # the next step is the first decision from where the rover was put down
        while not judge.done:
            stepped = await self._next_look(2 * decision_s)
            if stepped and fresh:
                fresh = False
                continue
            fresh = False
            pose = self.step_pose if stepped and self.step_pose is not None else self.body.advance()
            path[-1].append((pose.x, pose.y))
            for event in judge.observe(pose):
                if isinstance(event, CornerFailed) and event.placed is not None:
                    placed = self.put_down(event.placed)
                    judge.rebase(placed)
                    path.append([(placed.x, placed.y)])
                    fresh = True
        passed = tuple(e.corner for e in judge.events if isinstance(e, CornerPassed))
        failed = tuple(e for e in judge.events if isinstance(e, CornerFailed))
        return LapResult(direction, passed, failed, judge.decisions, tuple(tuple(p) for p in path))
