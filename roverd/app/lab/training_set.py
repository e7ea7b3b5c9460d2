"""One training set on the simulated rover, start to score: the daemon's own `Runtime` under
virtual time, with the operator a person on a phone.

The `Runtime` of `roverd run --sim` (its loops, mode machine, remote hub, learning loop and
evolution supervisor) runs on the simulated camera, link and chassis under a
`VirtualTimeLoop`; the operator is a `roverd.sim.person.Person`, one of the runtime's
remotes, with a reaction time, an attention span and the scripted operator's judgement.
The story follows thesis 4.2-4.3:
1. Train Vision: the person drives the training track; every step samples the road under
   the rover into the road library (30 samples).
2. Training: every step stores (frame, command) in the case store until there are
   `[cases] per_command` of each (25 in the roverd profile, 15 in the thesis's). The mode
   machine starts evolution once every command has 10 cases; from then on the supervisor runs
   as in the daemon: chunks of `[evolution] chunk_generations`, a new budget of
   `[evolution] generations` for every new case (the thesis profile) or
   `[evolution] generations_per_case` more (the roverd profile), each improved controller
   hot-swapped as it lands. The person waits in Training until the budget is spent.
3. Coaching (roverd profile): in Autonomous the person follows the rover over
   `[learning] coaching_laps` passes of the training track and presses where its judgement
   differs from the step the rover began; the mode machine stores corrections and
   approvals and evolution runs on (hot-swaps mid-pass).
4. Test: the rover drives the testing track clockwise and counter-clockwise in Autonomous
   under the protocol of `roverd.sim.course`; the person only watches and puts it back.

Evolution's compute time is modeled: a chunk of g generations lands g generations of the
cost model (`[sim] cost_model`, by layout, population and case rows; the shipped Raspberry
Pi 4 figures by default), or g / `[sim] evolution_generations_per_s` when that is set,
virtual seconds after it was sent (a `ModeledExecutor` around the pool or an inline
executor), so the same seed gives the same numbers inline or in a pool, and the rover's
story has the timing it would have on the rover.
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from roverd.app.config import RoverConfig
from roverd.app.daemon.runtime import Runtime
from roverd.app.lab.coaching_floor import PoseTaggingRenderer, RuleController, rule_of
from roverd.app.lab.modeled_chunks import ModeledChunks
from roverd.app.lab.rig import Rig, load_track, step_cap, switch, world_for
from roverd.app.lab.story_console import StoryConsole, Swap
from roverd.app.lab.training_result import LapRecord as LapRecord
from roverd.app.lab.training_result import TrainingSetResult as TrainingSetResult
from roverd.app.lab.virtual_time import VirtualTimeLoop, run
from roverd.app.learning.evolution_worker import InlineExecutor
from roverd.app.logs import EventLog
from roverd.core.cases import TrainingCases
from roverd.core.controller import Controller
from roverd.core.mode_events import ControllerChanged
from roverd.core.regions import RegionLayout, coverage, middle_third_share
from roverd.errors import InputError
from roverd.sim.course import Course
from roverd.sim.person import CoachedPass, Demonstration, Person
from roverd.sim.render import Renderer
from roverd.sim.rover import RoverParams
from roverd.sim.track import Pose
from roverd.sim.world import World

ImageU8 = npt.NDArray[np.uint8]
Progress = Callable[[str], None]

# Road samples taken in Train Vision (thesis 4.2.1).
ROAD_SAMPLES = 30
# The state files only matter to a restart, which a training set never has: they are saved
# this long after a change (the daemon's [runtime] save_delay_s is 1 s), which spares the
# story hundreds of writes of the case store and changes nothing it measures.
STORY_SAVE_DELAY_S = 600.0
# How often the person looks at the phone's status while it waits for evolution.
WAIT_POLL_S = 0.5


@dataclass(frozen=True)
class TrainingSetSpec:
    """What to run: regions, generations, how weights are found, the seed and the test track."""

    regions: str = "fixed10"
    generations: int = 200
    weights: Literal["evolve", "backprop"] = "evolve"
    seed: int = 1
    track: str = "testing"  # a built-in name or a track file path
    road_samples: int = ROAD_SAMPLES

    def __post_init__(self) -> None:
        RegionLayout.parse(self.regions)
        if self.generations < 1:
            raise InputError(f"generations {self.generations}: need at least 1")
        if self.road_samples < 1:
            raise InputError(f"road_samples {self.road_samples}: need at least 1")
        if self.seed < 0:
            raise InputError(f"seed {self.seed}: must be >= 0")


class _StoryLog(EventLog):
    """The daemon's event log as the story hears it: hot-swaps and evolution's start, no lines."""

    def __init__(self, on_event: Callable[[str, dict[str, object]], None]) -> None:
        super().__init__(echo=False)
        self._on_event = on_event
        self.counts: dict[str, int] = {}

    def __call__(self, event: str, **fields: object) -> None:
        self.counts[event] = self.counts.get(event, 0) + 1
        self._on_event(event, fields)


def run_training_set(
    spec: TrainingSetSpec,
    config: RoverConfig | None = None,
    *,
    executor: Executor | None = None,
    progress: Progress | None = None,
    on_controller: Callable[[Controller], None] | None = None,
    floor: bool = True,
) -> TrainingSetResult:
    """Run one training set end to end on the daemon's `Runtime` under virtual time; same spec
    and config, same numbers, whether `executor` is a process pool (one worker) or None
    (inline).

    With `config` None the built-in defaults of the `roverd` profile apply. `on_controller`
    sees every controller the supervisor swaps in. With `floor` (and coaching passes) the
    same person then coaches a rover driving the noise-free rule over as many passes
    (`coaching_floor`): the floor of the presses, one more run of the passes, no evolution.
    """
    config = config if config is not None else RoverConfig()
    config = config.model_copy(update={
        "evolution": config.evolution.model_copy(update={
            "regions": spec.regions, "weights": spec.weights, "seed": spec.seed,
            "generations": spec.generations}),
        "runtime": config.runtime.model_copy(update={"save_delay_s": STORY_SAVE_DELAY_S}),
    })
    console = StoryConsole(progress if progress is not None else (lambda _line: None))
    story = _Story(spec, config, executor or InlineExecutor(), console, on_controller)
    with tempfile.TemporaryDirectory(prefix="roverd-sim-") as state_dir:
        result = run(story.run(Path(state_dir)), VirtualTimeLoop())
    console.flush()
    laps = len(result.interventions)
    if not (floor and laps and story.controller is not None):
        return result
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="roverd-floor-") as state_dir:
        passes = run(coaching_floor(spec, config, story.controller, laps, story.pass_cap,
                                    Path(state_dir)), VirtualTimeLoop())
    for number, coached in enumerate(passes):
        console.line(f"floor pass {number + 1} of {laps} (the rover driving the noise-free rule): "
                     f"{coached.presses} presses ({coached.rule.needed} needed, "
                     f"{coached.rule.noise} noise, {coached.rule.agreeing} agreeing), "
                     f"{coached.placements} put back")
    return replace(
        result,
        coaching_floor=tuple(p.presses for p in passes),
        floor_needed=tuple(p.rule.needed for p in passes),
        floor_noise=tuple(p.rule.noise for p in passes),
        floor_agreeing=tuple(p.rule.agreeing for p in passes),
        floor_placements=tuple(p.placements for p in passes),
        floor_seconds=time.perf_counter() - t0,
    )


async def coaching_floor(
    spec: TrainingSetSpec, config: RoverConfig, base: Controller, laps: int, pass_cap: int,
    state_dir: Path,
) -> tuple[CoachedPass, ...]:
    """The floor of the coaching presses: the same person (its generators seeded as in the
    training set) coaching, over `laps` passes of the training track, a rover that drives the
    noise-free rule exactly (`RuleController`, through the daemon's parts, in Autonomous with
    coaching); its presses are the person's own noise. Nothing is learnt: the case store's
    bounds are out of reach, so evolution never starts, and the decision rule's options
    (hysteresis, a reversal's forward step, turning until the road) are off, so each step is the rule's."""
    floor_config = config.model_copy(update={
        "cases": config.cases.model_copy(update={"per_command": 1000, "min_per_command": 1000}),
        "learning": config.learning.model_copy(update={"hysteresis": 0.0, "reversal_forward": False,
                                                       "turn_until_road": 0.0}),
    })
    rig = Rig(spec.seed, floor_config, state_dir, EventLog(echo=False), InlineExecutor())
    tagger = PoseTaggingRenderer(rig.camera.renderer)
    rig.camera.show(tagger)
    rule = RuleController(base, rule_of(rig.person, tagger))
    passes = []
    async with rig:
        rig.runtime.state.controller = rule
        rig.runtime.events.put_nowait(ControllerChanged(True))
        await asyncio.sleep(0)
        await switch(rig.person, rig.runtime, "autonomous")
        for number in range(laps):
            passes.append(await rig.person.coach_pass(
                rig.training.track, 1 if number % 2 == 0 else -1, pass_cap))
        if rig.runtime.machine.evolving or rig.runtime.state.controller is not rule:
            raise InputError("the floor's rover learnt: its rule was swapped out")
    return tuple(passes)


class _Story:
    """One training set: the runtime, the person, and the steps of the story."""

    def __init__(
        self, spec: TrainingSetSpec, config: RoverConfig, executor: Executor, console: StoryConsole,
        on_controller: Callable[[Controller], None] | None,
    ) -> None:
        self.spec = spec
        self.config = config
        self.console = console
        self.on_controller = on_controller
        self.chunks = ModeledChunks(executor, config.sim)
        self.started_at = 0  # cases when evolution started
        self.pass_cap = 0  # steps allowed on a coaching pass
        self.controller: Controller | None = None  # the controller of the test laps
        self.runtime: Runtime | None = None
        self.person: Person | None = None
        self.log = _StoryLog(self._heard)

    def _heard(self, event: str, fields: dict[str, object]) -> None:
        runtime = self.runtime
        if runtime is None:
            return
        if event == "case" and self.person is not None:
            self.person.audit.stored(int(str(fields.get("frame"))), str(fields.get("kind")),
                                     str(fields.get("command")))
        elif event == "evolution_started" and not self.started_at:
            # said as it happens: a hot swap can land before the person's next step
            self.started_at = len(runtime.state.cases)
            self.say(f"training: every command has {self.config.cases.min_per_command} cases "
                     f"({_counts(runtime.state.cases)}): evolution starts")
        elif event == "controller_swapped":
            fitness, generation = fields.get("fitness"), fields.get("generation")
            if isinstance(fitness, float) and isinstance(generation, int):
                self.console.swap(Swap(asyncio.get_running_loop().time(), generation, fitness,
                                       len(runtime.state.cases)))
            if self.on_controller is not None and runtime.state.controller is not None:
                self.on_controller(runtime.state.controller)

    def say(self, line: str) -> None:
        """A line of the story, at the story's time (the hot swaps before it summed up first)."""
        self.console.line(line, asyncio.get_running_loop().time())

    async def run(self, state_dir: Path) -> TrainingSetResult:
        t0 = time.perf_counter()
        rig = Rig(self.spec.seed, self.config, state_dir, self.log, self.chunks)
        self.person, self.runtime = rig.person, rig.runtime
        async with rig:
            return await self._tell(rig.runtime, rig.person, rig.camera, rig.training, t0)

    async def _tell(
        self, runtime: Runtime, person: Person, camera: Any, training: World, t0: float,
    ) -> TrainingSetResult:
        config, sim, spec, say = self.config, self.config.sim, self.spec, self.say
        learning, state, machine = config.learning, runtime.state, runtime.machine
        track = training.track
        interval = config.drive.decision_interval_s

        # 1. Train Vision: every step samples the road under the rover
        await switch(person, runtime, "train_vision")
        demo = Demonstration()
        await person.demonstrate(track, lambda: len(state.library) >= spec.road_samples,
                                 sim.teacher_max_steps, demo)
        vision_steps = demo.steps
        say(f"train vision: {len(state.library)} road samples in {vision_steps} drive steps "
            f"({demo.presses} presses, {demo.taps} of them taps)")

        # 2. Training: every step stores a case; evolution starts when the mode machine says
        await switch(person, runtime, "training")
        cases, per_command = state.cases, config.cases.per_command
        try:
            await person.demonstrate(track, lambda: min(cases.counts) >= per_command,
                                     sim.teacher_max_steps, demo)
        except InputError:
            raise InputError(
                f"after {demo.steps - vision_steps} drive steps the cases are {_counts(cases)}, "
                f"not {per_command} of each; raise sim.teacher_max_steps") from None
        training_steps = demo.steps - vision_steps
        if not machine.evolving:
            raise InputError(
                f"the operator gave cases {_counts(cases)}: fewer than "
                f"{config.cases.min_per_command} of some command, so evolution never started")
        while_training = runtime.supervisor.generation
        say(f"training: library complete ({_counts(cases)}) after {training_steps} drive steps; "
            f"{while_training} generations ran while cases arrived")
        learning_started = time.perf_counter()
        await self._evolved(runtime)
        learning_seconds = time.perf_counter() - learning_started

        # 3. Coaching: in Autonomous the person follows the rover and presses
        laps = learning.coaching_laps if learning.coaching else 0
        turns = [corner.turn_deg for corner in track.corners]
        rover_params = RoverParams.from_config(sim)
        pass_cap = self.pass_cap = step_cap(track.length, turns, rover_params)
        passes: list[CoachedPass] = []
        if laps:
            await switch(person, runtime, "autonomous")
        for number in range(laps):
            coached = await person.coach_pass(track, 1 if number % 2 == 0 else -1, pass_cap)
            passes.append(coached)
            say(f"coaching pass {number + 1} of {laps}: {coached.presses} presses ({coached.taps} taps; "
                f"{coached.rule.needed} needed, {coached.rule.noise} noise, "
                f"{coached.rule.agreeing} agreeing) in {coached.steps} steps "
                f"({coached.looks_off_rule} of {coached.looks} looks differed from the noise-free "
                f"rule), {coached.placements} put back; corrections kept {cases.corrections}")
        if state.controller is None:
            raise InputError("evolution swapped in no controller; raise the generations")

        # 4. Test laps in Autonomous, unaided: the person stops the rover (Idle: no approvals
        # from here on, evolution stops), carries it to the test room and starts it again.
        # In a coached Autonomous evolution resumes on the same cases for one more budget.
        await switch(person, runtime, "idle")
        runtime.machine.ask_for_help = False  # the test judges the controller alone: nobody answers
        test_track = load_track(spec.track)
        course = Course(test_track)
        camera.show(Renderer(world_for(test_track, sim), sim))
        await switch(person, runtime, "autonomous")
        cap = step_cap(test_track.length, (corner.turn_deg for corner in course.corners), rover_params)
        laps_driven = []
        for direction in course.directions:
            lap = await person.test_lap(course, direction, cap, interval)
            say(f"test {direction}: passed {len(lap.passed)} of {len(course.corners)} corners; "
                f"failed {', '.join(f'{f.corner} ({f.reason})' for f in lap.failed) or 'none'}; "
                f"{lap.decisions} decisions")
            laps_driven.append(LapRecord.from_lap(lap))
        controller = self.controller = state.controller
        person.mode("idle")
        await asyncio.sleep(0)
        boxes = controller.boxes
        history = state.history  # the daemon's record of the lineage: the whole run, thinned
        loop = asyncio.get_running_loop()
        return TrainingSetResult(
            track=test_track.name,
            regions=spec.regions,
            weights=spec.weights,
            generations=runtime.supervisor.generation,
            seed=spec.seed,
            corners_passed=sum(len(lap.passed) for lap in laps_driven),
            corners_total=course.corners_total,
            coverage=float(coverage(boxes)),
            middle_third=float(middle_third_share(boxes)),
            best_fitness=float(controller.fitness),
            boxes=tuple((int(b[0]), int(b[1]), int(b[2]), int(b[3])) for b in boxes),
            fitness_curve=tuple(history.fitness),
            fitness_generations=tuple(history.generations),
            case_changes=tuple(self.chunks.case_changes),
            evolution_started_at=self.started_at,
            generations_while_training=while_training,
            road_samples=len(state.library),
            case_counts=cases.counts,
            teacher_steps=vision_steps + training_steps,
            laps=tuple(laps_driven),
            controller_json=controller.to_json(),
            profile=learning.profile,
            coaching_steps=sum(p.steps for p in passes),
            interventions=tuple(p.presses for p in passes),
            coaching_needed=tuple(p.rule.needed for p in passes),
            coaching_noise=tuple(p.rule.noise for p in passes),
            coaching_agreeing=tuple(p.rule.agreeing for p in passes),
            coaching_needed_close=tuple(p.rule.needed_close for p in passes),
            needed_at=tuple(tuple(p.rule.needed_at) for p in passes),
            coaching_looks=tuple(p.looks for p in passes),
            looks_off_rule=tuple(p.looks_off_rule for p in passes),
            corrections_kept=cases.corrections,
            decision_interval_s=interval,
            seconds=time.perf_counter() - t0,
            learning_seconds=learning_seconds,
            demonstration_presses=demo.presses,
            hands=person.hands.params.hands,
            demonstration_taps=demo.taps,
            coaching_taps=tuple(p.taps for p in passes),
            coaching_placements=tuple(p.placements for p in passes),
            coaching_look_s=tuple(p.look_s for p in passes),
            coaching_s=tuple(p.seconds for p in passes),
            questions_asked=tuple(p.asked for p in passes),
            questions_answered=tuple(p.answered for p in passes),
            questions_go_on=tuple(p.go_on for p in passes),
            questions_needed=tuple(p.asked_needed for p in passes),
            reaction_s=person.params.reaction_s,
            mean_reaction_s=float(np.mean(person.reactions)) if person.reactions else 0.0,
            lookaways=person.attention.lookaways,
            evolution_generations_per_s=self.chunks.generations_per_s,
            cost_model=self.chunks.model.machine if self.chunks.model is not None else "",
            chunks_sent=len(self.chunks.sent),
            virtual_seconds=loop.time(),
            frames_rendered=camera.rendered,
            label_agreement=person.audit.agreement,
            cases_refused=runtime.control.cases_refused,
        )

    async def _evolved(self, runtime: Runtime) -> None:
        """Wait (watching the phone's status) until evolution has spent its budget."""
        supervisor = runtime.supervisor
        while True:
            lineage = supervisor.lineage
            if lineage is not None and lineage.generation >= lineage.budget and not supervisor.running:
                return
            if not runtime.machine.evolving or (supervisor.last_error and not supervisor.running):
                # a failed chunk leaves the supervisor waiting for new data, which never comes
                raise InputError(f"evolution stopped before its budget: {supervisor.last_error}")
            await asyncio.sleep(WAIT_POLL_S)


def _counts(cases: TrainingCases) -> str:
    f, left, right = cases.counts
    return f"F{f}/L{left}/R{right}"


def first_frame(spec: TrainingSetSpec, config: RoverConfig | None = None) -> tuple[ImageU8, Pose]:
    """A clean camera frame from the test start pose (clockwise lap), for the report."""
    config = config if config is not None else RoverConfig()
    track = load_track(spec.track)
    course = Course(track)
    pose = course.route(course.directions[0]).start_pose
    renderer = Renderer(world_for(track, config.sim), config.sim)
    return renderer.render_clean(pose), pose


__all__ = [
    "TrainingSetResult",
    "TrainingSetSpec",
    "run_training_set",
]
