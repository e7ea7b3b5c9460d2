"""The evolved controller: regions + net weights + road library, deciding a command per frame.

Serialised as JSON (schema-validated on the way back in), with the histograms stored as
zlib-compressed float32 in base64 (version 2; version 1, uncompressed, is still read) so a
saved controller decides exactly like the one that was evolved. The road models are nearly
all zeros: compressed they take about 3 kB instead of 154 kB, and coaching saves the
controller up to twice a minute.
"""

from __future__ import annotations

import base64
import json
import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, ValidationError

from roverd.core.case_frames import check_frame_size
from roverd.core.commands import Command
from roverd.core.net import forward_one, n_weights
from roverd.core.regions import GRID_H, GRID_W, Boxes, RegionLayout
from roverd.core.vision import HistogramSpec, ImageArray, RoadLibrary
from roverd.errors import InputError, RoverError, StateError, first_problem

FORMAT = "roverd-controller"
VERSION = 2
# The road ahead is judged on the centre column of the lower half, above its bottom 80 px:
# x 280-360, y 240-400 of a 640 x 480 frame, the floor about 0.35-0.65 m straight ahead
# (where a person looking 0.45 m ahead looks). The bottom rows are no good for it: at the
# vertex of a sharp corner they still see the corner's own felt (docs/experiment.md).
ROAD_AHEAD_BOX = (280, 240, 360, 400)


class _SpecModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    space: str
    channels: list[int]
    bins: list[int]
    ranges: list[tuple[int, int]]


class _ControllerModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    format: Literal["roverd-controller"]
    version: Literal[1, 2]
    layout: str
    coords: list[int]
    weights: list[FiniteFloat]  # a NaN weight makes every output NaN: argmax says forward
    fitness: FiniteFloat  # a NaN fitness would never be beaten: no hot-swap ever again
    spec: _SpecModel
    capacity: int = Field(ge=1)
    histograms_shape: list[int]
    histograms_b64: str | None = None  # version 1: the float32 bytes
    histograms_zlib_b64: str | None = None  # version 2: the float32 bytes, zlib-compressed
    provenance: dict[str, Any] = {}


@dataclass
class Controller:
    """Everything needed to drive: which boxes to look at, the net, and the road models."""

    layout: RegionLayout
    coords: npt.NDArray[np.int64]
    weights: npt.NDArray[np.float64]
    library: RoadLibrary
    fitness: float
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.coords = np.asarray(self.coords, dtype=np.int64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        if self.weights.shape != (n_weights(self.layout.n),):
            raise InputError(
                f"weights: layout {self.layout.name} needs {n_weights(self.layout.n)} weights, "
                f"got shape {self.weights.shape}"
            )
        self.boxes: Boxes = self.layout.boxes(self.coords)
        if len(self.library) == 0:
            raise InputError("library: a controller needs at least one road histogram")

    def region_values(self, frame_bgr: ImageArray) -> npt.NDArray[np.float32]:
        """Algorithm 1 over this controller's regions, for a 640 x 480 BGR frame."""
        return self.library.region_probabilities(check_frame_size(frame_bgr), self.boxes)

    def outputs(self, frame_bgr: ImageArray) -> npt.NDArray[np.float64]:
        """Net outputs (forward, left, right) for one frame."""
        return np.asarray(forward_one(self.weights, self.region_values(frame_bgr)), dtype=np.float64)

    def road_ahead(self, frame_bgr: ImageArray) -> float:
        """Algorithm 1's road probability of `ROAD_AHEAD_BOX`, the floor straight ahead:
        about 0 where it is not felt, the road's own value (about 0.95) where it is."""
        frame = check_frame_size(frame_bgr)
        box = np.array([ROAD_AHEAD_BOX], dtype=np.int32)
        return float(self.library.region_probabilities(frame, box)[0])

    def decide(self, frame_bgr: ImageArray) -> Command:
        """The command with the largest output."""
        return Command(int(np.argmax(self.outputs(frame_bgr))))

    def decider(
        self, hysteresis: float = 0.0, reversal_forward: bool = False, reversal_every: int = 1,
        turn_until_road: float = 0.0, turn_until_road_steps: int = 12,
        turn_until_road_starts: bool = False,
    ) -> Decider:
        """A stateful decider for driving with this controller (see `Decider`)."""
        return Decider(self, hysteresis, reversal_forward, reversal_every, turn_until_road,
                       turn_until_road_steps, turn_until_road_starts)

    def to_json(self) -> str:
        """JSON text that `from_json` reads back to an identical controller."""
        hists = np.ascontiguousarray(self.library.histograms, dtype="<f4")
        return json.dumps(
            {
                "format": FORMAT,
                "version": VERSION,
                "layout": self.layout.name,
                "coords": [int(c) for c in self.coords],
                "weights": [float(w) for w in self.weights],
                "fitness": float(self.fitness),
                "spec": self.library.spec.to_dict(),
                "capacity": self.library.capacity,
                "histograms_shape": list(hists.shape),
                "histograms_zlib_b64": base64.b64encode(zlib.compress(hists.tobytes(), 6)).decode("ascii"),
                "provenance": self.provenance,
            }
        )

    @classmethod
    def from_json(cls, text: str, source: str = "controller") -> Controller:
        """Parse and validate; StateError names the source and the bad field."""
        try:
            model = _ControllerModel.model_validate_json(text)
        except ValidationError as error:
            raise StateError(f"{source}: {first_problem(error)}") from None
        try:
            layout = RegionLayout.parse(model.layout)
        except RoverError as error:
            raise StateError(f"{source}: layout: {error}") from None
        if len(model.coords) != layout.n_coord_genes:
            raise StateError(
                f"{source}: coords: layout {layout.name} needs {layout.n_coord_genes} grid "
                f"coordinates, got {len(model.coords)}"
            )
        for i, value in enumerate(model.coords):
            high = (GRID_W if i % 2 == 0 else GRID_H) - 1
            if not 0 <= value <= high:
                axis = "x" if i % 2 == 0 else "y"
                raise StateError(
                    f"{source}: coords.{i}: {axis} = {value} is off the grid (0..{high}); the file "
                    "was not written by roverd or was changed by hand"
                )
        try:
            spec = HistogramSpec.from_dict(model.spec.model_dump())
            shape = tuple(model.histograms_shape)
            raw = _histogram_bytes(model, 4 * math.prod(shape))
            hists = np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)
            library = RoadLibrary.from_histograms(spec, hists, model.capacity)
            return cls(
                layout,
                np.array(model.coords, dtype=np.int64),
                np.array(model.weights, dtype=np.float64),
                library,
                model.fitness,
                model.provenance,
            )
        except (RoverError, ValueError) as error:
            raise StateError(f"{source}: {error}") from None


def _histogram_bytes(model: _ControllerModel, size: int) -> bytes:
    """The road models' float32 bytes as the file's version holds them (ValueError when they
    are missing, not base64, or not zlib data of `size` bytes)."""
    field = "histograms_b64" if model.version == 1 else "histograms_zlib_b64"
    text = getattr(model, field)
    if text is None:
        raise ValueError(f"{field}: missing (version {model.version})")
    data = base64.b64decode(text, validate=True)
    if model.version == 1:
        return data
    inflate = zlib.decompressobj()
    try:
        raw = inflate.decompress(data, size + 1)  # never more than the shape holds
    except zlib.error as error:
        raise ValueError(f"{field}: not zlib data ({error})") from None
    if len(raw) != size or not inflate.eof:
        raise ValueError(f"{field}: not the {size} bytes histograms_shape says")
    return raw


_OPPOSITE = {Command.LEFT: Command.RIGHT, Command.RIGHT: Command.LEFT}


class Decider:
    """Decides frame after frame with one controller; the thesis's argmax, and two options.

    `reversal_forward`: a turn straight after the opposite turn becomes a forward step. A net
    that says "left" at one heading and "right" one turn step further right has told us the
    road lies between the two headings, so it is ahead. Without this, such a net turns back
    and forth on the spot near a corner until the protocol fails it for "no progress".
    `reversal_every` K bounds it: at most one forced forward step in any K decisions in a
    row; a reversal sooner than that is driven as decided. Unbounded (K = 1, or 2, since a
    forced step is never itself followed by a reversal), L R L R L R R R becomes
    L F L F L F R R: at a right corner whose first swing is left, the rover arcs left off
    the road instead of turning back to decide again.

    `hysteresis` h > 0: the command changes only when the new winner's output leads the
    previous command's output by at least h; otherwise the previous command is repeated.
    Both off is the thesis's plain argmax.

    `turn_until_road` r > 0: a forward step straight after a turn, decided by the net while
    the road ahead (`Controller.road_ahead`, the floor straight ahead) is below r, continues
    the turn instead: the rover is turning at a corner whose outgoing road is not in view
    yet, and a step forward there leaves the felt. At most `turn_until_road_steps` such steps
    in a row (a forward step driven ends the run); never a forced forward step of
    `reversal_forward`, never without a road value (`choose(outputs)` alone).
    `turn_until_road_starts`: the rule may also start a turn. A forward step after a forward
    step (or after a reset) with the road ahead below r turns the way of the net's larger
    turn output: a net that never began turning drives straight off at a corner whose
    outgoing road is outside the view. The same bound counts these steps.

    `reset()` forgets the history; the daemon calls it on every mode change, fault and stop,
    the simulator also when the rover is put down by hand.
    """

    def __init__(
        self, controller: Controller, hysteresis: float = 0.0, reversal_forward: bool = False,
        reversal_every: int = 1, turn_until_road: float = 0.0, turn_until_road_steps: int = 12,
        turn_until_road_starts: bool = False,
    ) -> None:
        if not 0.0 <= hysteresis <= 1.0:
            raise InputError(f"hysteresis {hysteresis}: must be in 0..1 (outputs are sigmoids)")
        if reversal_every < 1:
            raise InputError(
                f"reversal_every {reversal_every}: must be >= 1 (1: every reversal becomes forward)"
            )
        if not 0.0 <= turn_until_road <= 1.0:
            raise InputError(
                f"turn_until_road {turn_until_road}: must be in 0..1 (a road probability; 0: off)"
            )
        if turn_until_road_steps < 1:
            raise InputError(f"turn_until_road_steps {turn_until_road_steps}: must be >= 1")
        self.controller = controller
        self.hysteresis = hysteresis
        self.reversal_forward = reversal_forward
        self.reversal_every = reversal_every
        self.turn_until_road = turn_until_road
        self.turn_until_road_steps = turn_until_road_steps
        self.turn_until_road_starts = turn_until_road_starts
        self.previous: Command | None = None
        self._since_forced: int | None = None  # decisions since the last forced forward step
        self._turned_on = 0  # forward decisions turned on since the last forward step driven

    def reset(self) -> None:
        """Forget the previous command and the last forced step (the rover was picked up or
        put down, the mode changed, a fault or a stop interrupted the drive)."""
        self.previous = None
        self._since_forced = None
        self._turned_on = 0

    def choose(self, outputs: npt.ArrayLike, road_ahead: float | None = None) -> Command:
        """The command for net outputs (forward, left, right), remembering it; `road_ahead`
        (`Controller.road_ahead` of the same frame) is what `turn_until_road` reads."""
        out = np.asarray(outputs, dtype=np.float64)
        best = Command(int(np.argmax(out)))
        previous = self.previous
        if previous is not None and best != previous and out[best] - out[previous] < self.hysteresis:
            best = previous
        if self._since_forced is not None:
            self._since_forced += 1
        if (
            self.reversal_forward
            and previous is not None
            and _OPPOSITE.get(previous) == best
            and (self._since_forced is None or self._since_forced >= self.reversal_every)
        ):
            best = Command.FORWARD
            self._since_forced = 0
        elif (
            best == Command.FORWARD
            and road_ahead is not None
            and road_ahead < self.turn_until_road
            and self._turned_on < self.turn_until_road_steps
        ):
            if previous is not None and previous != Command.FORWARD:
                best = previous
                self._turned_on += 1
            elif self.turn_until_road_starts:
                best = Command.LEFT if out[Command.LEFT] >= out[Command.RIGHT] else Command.RIGHT
                self._turned_on += 1
        if best == Command.FORWARD:
            self._turned_on = 0
        self.previous = best
        return best

    def decide(self, frame_bgr: ImageArray) -> Command:
        """The command for one 640 x 480 frame."""
        frame = check_frame_size(frame_bgr)
        road = self.controller.road_ahead(frame) if self.turn_until_road > 0 else None
        return self.choose(self.controller.outputs(frame), road)
