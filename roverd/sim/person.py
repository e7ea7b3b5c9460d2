"""The operator as a person: a phone client with a reaction time, an attention span, the
Teacher's noisy judgement and a person's hands, driving the daemon through its remote hub.

The person is a `RemoteChannel` (roverd/ports.py) run by the daemon's `Runtime` like the phone
page: it claims the wheel and pings every 0.25 s while it is there (so it watches Autonomous).
Its hands (`roverd.sim.hands`) press, tap and let go of the page's buttons; what the page
sends for that (a `drive` repeated every 100 ms while held, a `release`) goes to the hub. Its
eyes are the simulated chassis (`SimBody`): it sees the true pose, and each step the rover
begins (`SimBody.on_command`); its hands pick the rover up and put it down.

What it does with them (docs/simulator.md, "The operator as a person"):
- It judges a scene when a step begins, or `look_s` after its last look when nothing
  happens; the judgement is the Teacher's (look-ahead, dead band, slowly drifting
  misjudgement, a wrong button now and then).
- Acting on a judgement takes a reaction time drawn per press from an ex-Gaussian (the
  shape of human choice reaction times), scaled to the mean `reaction_s`; 0 acts at once.
  Meanwhile the world goes on; one reaction (and one gesture) at a time.
- A turn it judges short (within `tap_margin_deg` beyond the dead band) is tapped; anything
  else is held over the following steps until a judgement says otherwise. How a change of
  button reaches the page is the hands' (one thumb: release, travel, press).
- It looks away now and then (a Poisson process, `lookaway_per_min`, exponential durations
  of mean `lookaway_s`): no judgement, no put-back, the button stays as it was.
- Demonstrating (Train Vision, Training) it presses its judgement whenever it differs from
  what is held. Coaching (Autonomous) it presses only when its judgement differs from the
  step the rover began (the rover's own step is driven first), and lets go when a judgement
  no longer agrees with its press. On a test lap it only watches (pings) and puts the rover
  back where the protocol says (`roverd.sim.course.drive_lap`).
- When the rover leaves the felt it lets go, picks it up and puts it back on the centreline.
- Coaching a rover that asks for help, it looks when asked and otherwise now and then, and
  answers the questions (`roverd.sim.watching`, which also counts its looking time).

What it meant against what was stored is `roverd.sim.label_audit`'s; its looks and presses
against the noise-free rule (each press needed, noise or agreeing) are `roverd.sim.noise`'s.
Every random draw comes from generators seeded by the caller, one each for judgement,
reactions, attention, the placing hand and the hands on the page, so
changing one parameter does not reshuffle the others.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from roverd.core.commands import Command
from roverd.core.remote import ClientMessage, ModeMessage, ModeName, PingMessage, ServerMessage
from roverd.errors import InputError
from roverd.ports import RemoteHub
from roverd.sim.course import Course, Direction, LapResult, drive_lap
from roverd.sim.devices import SimBody, SimCamera
from roverd.sim.hands import HandParams, Hands
from roverd.sim.label_audit import LabelAudit
from roverd.sim.settings import SimConfig
from roverd.sim.teacher import END_MARGIN_M, Teacher, start_of
from roverd.sim.track import Pose, Track, wrap_angle
from roverd.sim.watching import CoachedPass as CoachedPass
from roverd.sim.watching import Demonstration as Demonstration
from roverd.sim.watching import asking, coach_when_asked

STANDING_POLL_S = 0.02  # how often a step-by-step person checks that the rover stands
CLIENT = "person"
PING_S = 0.25  # the page pings this often while it is shown (roverd/web/app.js)
# The shape of a choice reaction time: ex-Gaussian (a Gaussian plus an exponential tail),
# mu 0.40 s, sigma 0.05 s, tau 0.15 s, so a mean of 0.55 s with most presses in 0.4-0.75 s
# (docs/simulator.md gives the sources). `reaction_s` scales all three to another mean.
REACTION_MU_S = 0.40
REACTION_SIGMA_S = 0.05
REACTION_TAU_S = 0.15
REACTION_MEAN_S = REACTION_MU_S + REACTION_TAU_S


@dataclass(frozen=True)
class PersonParams:
    """How fast the person reacts, how often and how long it looks away, how often it looks."""

    reaction_s: float = REACTION_MEAN_S
    lookaway_per_min: float = 1.0
    lookaway_s: float = 1.0
    look_s: float = 0.5  # with nothing happening, it looks again this long after its last look
    placement_noise_m: float = 0.02
    placement_noise_deg: float = 4.0
    step_by_step: bool = False  # demonstrating, it taps one step at a time, the rover standing
    watch_every_s: float = 0.0  # coaching a rover that asks: it glances this often (roverd.sim.watching)
    answer_hold: bool = False  # it answers a question as a watcher presses (held until it disagrees)

    def __post_init__(self) -> None:
        for name in ("reaction_s", "lookaway_per_min", "lookaway_s", "placement_noise_m",
                     "placement_noise_deg", "watch_every_s"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise InputError(f"person {name} {value}: must be a finite number >= 0")
        if not self.look_s > 0:
            raise InputError(f"person look_s {self.look_s}: must be > 0")

    @classmethod
    def from_config(cls, config: SimConfig, look_s: float = 0.5) -> PersonParams:
        return cls(config.person_reaction_s, config.person_lookaway_per_min,
                   config.person_lookaway_s, look_s, config.placement_noise_m,
                   config.placement_noise_deg, config.person_pace == "step_by_step",
                   config.person_watch_every_s, config.person_answer == "hold")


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
        hands: HandParams | None = None,
    ) -> None:
        """`commands`: the wheel speeds of each drive command (how the person tells what the
        rover is doing); `seed`: the person's random generators are spawned from it."""
        self.params = params if params is not None else PersonParams.from_config(sim)
        self.teacher = teacher if teacher is not None else Teacher(sim)
        self.body = body
        self.camera = camera
        self.commands = dict(commands)
        sequence = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        judge, react, attend, hand, fingers = (np.random.default_rng(s) for s in sequence.spawn(5))
        self.judge_rng, self.react_rng, self.hand_rng = judge, react, hand
        self.attention = Attention(self.params.lookaway_per_min, self.params.lookaway_s, attend)
        self.hands = Hands(hands if hands is not None else HandParams.from_config(sim), self.send, fingers)
        self.audit = LabelAudit(self.teacher, camera)
        self.hub: RemoteHub | None = None
        self.connected = asyncio.Event()
        self.errors: list[ServerMessage] = []
        self.status: dict[str, object] = {}
        self.steps = 0  # steps the rover began, seen by the person
        self.doing: Command | None = None  # the command of the step begun last
        self.step_pose: Pose | None = None  # the rover's pose when that step began
        self.reactions: list[float] = []
        self._stepped = asyncio.Event()
        self._demo: tuple[Track, int, float] | None = None  # track, direction, pass start odometer
        body.on_command.append(self._seen)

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
            self.hands.stop()

    def _deliver(self, message: ServerMessage) -> None:
        if message.type == "error":
            self.errors.append(message)

    def publish_status(self, status: dict[str, object]) -> None:
        self.status = status

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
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

    @property
    def held(self) -> Command | None:
        """The command the page holds for the person."""
        return self.hands.held

    def release(self) -> None:
        """Let go of every button."""
        self.hands.let_go()

    async def _press(
        self, command: Command, error: float, record: Demonstration | CoachedPass, *, tap: bool = False
    ) -> None:
        """Press `command`, judged with the road `error` radians off: a short turn is tapped
        (and every press with `tap`)."""
        tolerance = self.teacher.params.tolerance
        tap = tap or (command is not Command.FORWARD and (
            abs(error) - tolerance <= math.radians(self.hands.params.tap_margin_deg)))
        taps = self.hands.taps
        await self.hands.press(command, tap=tap)
        record.presses += 1
        record.taps += self.hands.taps - taps

    # ------------------------------------------------------------------ eyes and hands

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

    async def _until_standing(self) -> None:
        """Wait until the rover's tracks stand still (the step begun last is over)."""
        while self.body.wheels != (0.0, 0.0):
            await asyncio.sleep(STANDING_POLL_S)
            self.body.advance()  # the firmware's watchdog stops the wheels in advance()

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
        if self.params.step_by_step and isinstance(record, Demonstration):
            await self._until_standing()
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
        """Drive passes of `track` pressing the judged command, until `until()` is true; the
        passes go on from where the last call left them (Train Vision, then Training)."""
        teacher = self.teacher
        if self._demo is None or self._demo[0] is not track:
            self._put_on_centreline(track, start_of(track), 1)
            self._demo = (track, 1, self.body.rover.odometer)
        self.audit.teaching = (track, self._demo[1])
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
                self.audit.teaching = (track, direction)
                continue
            judged, error = teacher.judge(track, pose, direction, self.judge_rng)
            if judged != self.held or self.params.step_by_step:
                await self.react()
                if until():
                    break
                await self._press(judged, error, record, tap=self.params.step_by_step)
        self.release()
        record.steps += self.steps - first
        self.audit.teaching = None

    # ------------------------------------------------------------------ coaching

    async def coach_pass(self, track: Track, direction: int, max_steps: int) -> CoachedPass:
        """Follow the rover driving itself over one pass of `track` and press where the
        judgement differs from what it does (module docstring); a rover that asks for help is
        coached as `roverd.sim.watching` says (the person looks when asked)."""
        if asking(self):
            return await coach_when_asked(self, track, direction, max_steps)
        teacher = self.teacher
        started = self.now()
        self.release()
        self._put_on_centreline(track, start_of(track), direction)
        self.audit.teaching = (track, direction)
        record = CoachedPass(direction)
        first, odometer = self.steps, self.body.rover.odometer
        while self.steps - first < max_steps:
            seen = await self._glance(track, direction, odometer, record)
            if seen is None:
                continue
            pose, record.finished = seen
            if record.finished:
                break
            judged, error = teacher.judge(track, pose, direction, self.judge_rng)
            intended = teacher.intended(track, pose, direction)
            record.rule.judged(judged, intended)
            held, doing, began = self.held, self.doing, self.step_pose
            if held is None:
                wanted = None if judged == doing or doing is None else judged
            else:
                wanted = held if judged == held else None
            if wanted != held:
                await self.react()
                if wanted is None:
                    self.release()
                else:
                    # sorted by the moment it reacts to (the rule there) and the step then
                    # begun (the rule where it began)
                    step_rule, close = teacher.step_judged(track, began, direction, doing)
                    record.rule.pressed(wanted, doing, step_rule, intended, track.progress(pose.x, pose.y, 1),
                                        close)
                    await self._press(wanted, error, record)
        self.release()
        record.steps = self.steps - first
        record.look_s = record.seconds = self.now() - started  # it watched the whole pass
        self.audit.teaching = None
        return record

    # ------------------------------------------------------------------ the test protocol

    async def test_lap(
        self, course: Course, direction: Direction, max_decisions: int, decision_s: float
    ) -> LapResult:
        """One lap of the test protocol (`roverd.sim.course.drive_lap`) with the rover in
        Autonomous, the person the protocol's driver (`LapWatcher`). The phone stays connected
        and never presses."""
        self.release()
        return await drive_lap(course, direction, LapWatcher(self, decision_s), max_decisions=max_decisions)


class LapWatcher:
    """The person at a test lap, as the protocol's `Driver`: the pose after each decision is
    judged when the next step begins (or `2 * decision_s` passed without one); the person puts
    the rover down where the protocol says, and the first step from there is its decision."""

    def __init__(self, person: Person, decision_s: float) -> None:
        self.person = person
        self.decision_s = decision_s
        self._fresh = True  # the next step is the first decision from where the rover was put down

    def place(self, pose: Pose) -> Pose:
        self._fresh = True
        return self.person.put_down(pose)

    async def step(self) -> Pose:
        person = self.person
        while True:
            stepped = await person._next_look(2 * self.decision_s)
            fresh, self._fresh = self._fresh, False
            if not (stepped and fresh):
                break
        if stepped and person.step_pose is not None:
            return person.step_pose
        return person.body.advance()
