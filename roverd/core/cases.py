"""Training cases (frame, command): a bounded library per command, and the compact table evolution uses.

A case keeps what evolution needs of its frame and nothing more: the colour histogram of
each 20 px cell of the grid (`HistogramSpec.cell_histograms`), zlib-compressed, about 40 kB
against 530-710 kB for the frame as PNG. It is exact: the value of any grid box under any
road library is computed from it as from the frame, and a mirrored frame is the same cells
in reversed column order. Evolution gets a CaseTable holding, per case, the cell integral
image of every road model's summed probability, from which the value of any grid box is
four lookups.
"""

from __future__ import annotations

import zlib
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from roverd.core.commands import COMMANDS, Command
from roverd.core.regions import (
    CELL,
    FIXED_H,
    FIXED_W,
    FRAME_H,
    FRAME_W,
    GRID_H,
    GRID_W,
    TILE_H,
    TILE_W,
    RegionLayout,
)
from roverd.core.vision import HistogramSpec, ImageArray, RoadLibrary, check_frame
from roverd.errors import InputError, StateError

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]


# Cases per slice when the value of every box is computed: keeps the (cases, boxes, models)
# scratch near 3 MB for the 768 fixed placements and 30 road models.
BOX_CHUNK = 32
# Mirroring a frame left-right swaps the two turn commands: (forward, left, right) -> (F, R, L).
MIRRORED_COMMAND = np.array([int(Command.FORWARD), int(Command.RIGHT), int(Command.LEFT)], dtype=np.int64)


def check_frame_size(frame_bgr: object, name: str = "frame_bgr") -> ImageArray:
    """The frame, if it is a 640 x 480 BGR uint8 image; InputError naming the size otherwise."""
    frame = check_frame(frame_bgr, name)
    h, w = frame.shape[:2]
    if (w, h) != (FRAME_W, FRAME_H):
        raise InputError(
            f"{name}: expected a {FRAME_W} x {FRAME_H} BGR frame (the region grid is {GRID_W} x "
            f"{GRID_H} cells of {CELL} px), got {w} x {h}; set [camera] width = "
            f"{FRAME_W} and height = {FRAME_H}, or resize frames before they reach the core"
        )
    return frame


def mirror_integrals(integrals: FloatArray) -> FloatArray:
    """Cell integrals (C, 25, 33, k) of the left-right mirrored frames, exactly.

    The 32-column grid is symmetric about the frame's centre, so mirroring a frame only
    reverses the order of its cell columns; each cell's own histogram is unchanged.
    """
    out = np.zeros_like(integrals, dtype=np.float32)
    for c in range(integrals.shape[0]):  # case by case: the float64 scratch stays small
        whole = integrals[c].astype(np.float64)
        cells = whole[1:, 1:] - whole[:-1, 1:] - whole[1:, :-1] + whole[:-1, :-1]
        out[c, 1:, 1:] = cells[:, ::-1].cumsum(axis=0).cumsum(axis=1)
    return out


@dataclass(frozen=True)
class CaseTable:
    """What evolution needs of the training cases: cell integrals (C, 25, 33, k) and labels (C,).

    `fingerprint` is that of the road library the integrals were computed with ("" when the
    table was built by hand): a controller must carry that library and no other.
    """

    integrals: FloatArray
    labels: IntArray
    fingerprint: str = ""

    def __post_init__(self) -> None:
        if self.integrals.ndim != 4 or self.integrals.shape[1:3] != (GRID_H + 1, GRID_W + 1):
            raise InputError(
                f"integrals: expected (C, {GRID_H + 1}, {GRID_W + 1}, k), got {self.integrals.shape}"
            )
        if self.labels.shape != (self.integrals.shape[0],):
            raise InputError(f"labels: expected ({self.integrals.shape[0]},), got {self.labels.shape}")

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def with_mirrored(self) -> CaseTable:
        """This table followed by every case mirrored left-right, its turn label swapped."""
        return CaseTable(
            np.concatenate([self.integrals, mirror_integrals(self.integrals)]),
            np.concatenate([self.labels, MIRRORED_COMMAND[self.labels]]),
            self.fingerprint,
        )

    def box_values(self, x0: IntArray, y0: IntArray, x1: IntArray, y1: IntArray) -> FloatArray:
        """Region values (C, *shape) of cell boxes [x0, x1) x [y0, y1): mean probability, max over models."""
        area = ((x1 - x0) * (y1 - y0) * CELL * CELL).astype(np.float32)
        out = np.empty((len(self), *np.shape(x0)), dtype=np.float32)
        for start in range(0, len(self), BOX_CHUNK):  # in chunks: (C, boxes, k) would be large
            i = self.integrals[start : start + BOX_CHUNK]
            sums = i[:, y1, x1] - i[:, y0, x1] - i[:, y1, x0] + i[:, y0, x0]
            out[start : start + BOX_CHUNK] = sums.max(axis=-1) / area
        return out


class RegionValues:
    """The region value of every box a layout can place, per case; a generation is one gather."""

    @classmethod
    def stacked(cls, layout: RegionLayout, rows: Sequence[FloatArray]) -> RegionValues:
        """Values built from per-case rows (each `RegionValues(...).values[0]` of one case)."""
        values = cls.__new__(cls)
        values.layout = layout
        values.values = np.stack(rows).astype(np.float32, copy=False)
        if layout.kind == "variable":
            _, _, values._ypair = cls._pairs(GRID_H)
            _, _, values._xpair = cls._pairs(GRID_W)
        return values

    def __init__(self, table: CaseTable, layout: RegionLayout) -> None:
        self.layout = layout
        fw, fh = FIXED_W // CELL, FIXED_H // CELL
        if layout.kind == "static":
            tx, ty = np.meshgrid(np.arange(0, GRID_W, TILE_W // CELL), np.arange(0, GRID_H, TILE_H // CELL))
            x0, y0 = tx.ravel(), ty.ravel()
            self.values = table.box_values(x0, y0, x0 + TILE_W // CELL, y0 + TILE_H // CELL)
        elif layout.kind == "fixed":
            gy, gx = np.mgrid[0:GRID_H, 0:GRID_W]
            x0, y0 = gx.ravel(), gy.ravel()
            x1, y1 = np.minimum(x0 + fw, GRID_W), np.minimum(y0 + fh, GRID_H)
            self.values = table.box_values(x0, y0, x1, y1)  # (C, 24 * 32), index y * 32 + x
        else:
            self.values = self._variable_table(table)

    @staticmethod
    def _pairs(size: int) -> tuple[IntArray, IntArray, IntArray]:
        lo, hi = np.triu_indices(size + 1, k=1)
        index = np.full((size + 1, size + 1), -1, dtype=np.int64)
        index[lo, hi] = np.arange(len(lo))
        return lo.astype(np.int64), hi.astype(np.int64), index

    def _variable_table(self, table: CaseTable) -> FloatArray:
        ylo, yhi, self._ypair = self._pairs(GRID_H)
        xlo, xhi, self._xpair = self._pairs(GRID_W)
        area = ((yhi - ylo)[:, None] * (xhi - xlo)[None, :] * CELL * CELL).astype(np.float32)
        out = np.empty((len(table), len(ylo), len(xlo)), dtype=np.float32)
        for c in range(len(table)):
            strip = table.integrals[c, yhi] - table.integrals[c, ylo]  # (Y pairs, 33, k)
            sums = strip[:, xhi] - strip[:, xlo]  # (Y pairs, X pairs, k)
            out[c] = sums.max(axis=-1) / area
        return out

    def inputs(self, coords: npt.ArrayLike) -> FloatArray:
        """Net inputs (P, C, n) for a population's coordinate genes (P, n_coord_genes)."""
        c = np.rint(np.asarray(coords)).astype(np.int64)
        if self.layout.kind == "static":
            return np.broadcast_to(self.values[None], (c.shape[0], *self.values.shape))
        pts = c.reshape(c.shape[0], -1, 2)
        xs = np.clip(pts[..., 0], 0, GRID_W - 1)
        ys = np.clip(pts[..., 1], 0, GRID_H - 1)
        if self.layout.kind == "fixed":
            gathered = self.values[:, ys * GRID_W + xs]  # (C, P, n)
        else:
            xa, xb = xs[:, 0::2], xs[:, 1::2]
            ya, yb = ys[:, 0::2], ys[:, 1::2]
            xi = self._xpair[np.minimum(xa, xb), np.maximum(xa, xb) + 1]
            yi = self._ypair[np.minimum(ya, yb), np.maximum(ya, yb) + 1]
            gathered = self.values[:, yi, xi]
        return np.ascontiguousarray(gathered.transpose(1, 0, 2))


def encode_frame(frame_bgr: ImageArray) -> bytes:
    """Lossless PNG bytes of a frame (fast compression level)."""
    import cv2

    ok, buffer = cv2.imencode(".png", frame_bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise InputError("frame_bgr: OpenCV could not encode the frame as PNG")
    return bytes(buffer)


def decode_frame(data: bytes) -> ImageArray:
    """The BGR frame of PNG (or JPEG) bytes; StateError when they are not an image."""
    import cv2

    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise StateError("a stored training frame is not a readable image")
    return np.asarray(image, dtype=np.uint8)


CellArray = npt.NDArray[np.uint16]


def pack_cells(cells: CellArray) -> bytes:
    """Compressed bytes of a case's cell histograms (fast zlib; mostly zeros)."""
    return zlib.compress(np.ascontiguousarray(cells, dtype="<u2").tobytes(), 1)


def unpack_cells(data: bytes, spec: HistogramSpec) -> CellArray:
    """The (24, 32, bins) cell histograms of `pack_cells` bytes; StateError when they do not fit."""
    try:
        raw = zlib.decompress(data)
    except zlib.error as error:
        raise StateError(f"stored cell histograms are not zlib data ({error})") from None
    shape = (GRID_H, GRID_W, spec.total_bins)
    if len(raw) != 2 * GRID_H * GRID_W * spec.total_bins:
        raise StateError(
            f"stored cell histograms hold {len(raw)} bytes, not the {2 * np.prod(shape)} of "
            f"{shape[0]} x {shape[1]} cells x {shape[2]} bins ({spec}); was [vision] changed?"
        )
    cells = np.frombuffer(raw, dtype="<u2").reshape(shape)
    if int(cells.sum(dtype=np.int64)) > FRAME_W * FRAME_H:
        raise StateError("stored cell histograms count more pixels than a frame has")
    return cells.astype(np.uint16)


CaseSource = Literal["demonstration", "correction", "approval"]
CASE_SOURCES: tuple[CaseSource, ...] = ("demonstration", "correction", "approval")


@dataclass
class _Case:
    cells: bytes  # pack_cells of the frame's cell histograms
    command: Command
    serial: int
    source: CaseSource = "demonstration"


Replacement = Literal["oldest", "spread", "first"]
REPLACEMENTS: tuple[Replacement, ...] = ("oldest", "spread", "first")


@dataclass
class TrainingCases:
    """Bounded per-command library of (frame, command) cases, demonstrations and corrections.

    Demonstrations (Training mode) fill `per_command` per command. When a command's are
    full, `replacement="oldest"` (the thesis's bounded library) drops its oldest case;
    `"spread"` drops the case whose neighbours in time are closest together, so the kept
    cases stay spread over the whole drive (an operator presses forward far more often than
    left or right, and with "oldest" all forward cases end up from the last metre of road,
    docs/experiment.md); `"first"` keeps the first `per_command` and ignores the rest.

    Coached cases come from Autonomous with the operator watching: a correction (the
    operator's press overrode the controller: a state the rover reached by itself) or an
    approval (the operator saw the controller's command and let it stand). They have their
    own `coached_per_command` per command, replaced by the same rule, so they never push
    demonstrations out. Keeping approvals beside corrections matters with a noisy operator:
    corrections alone are exactly the steps where the operator's judgement disagreed with
    the controller, so they over-represent the operator's errors (docs/experiment.md).
    With 0, coached cases are not kept at all.
    """

    per_command: int = 15
    min_per_command: int = 10
    replacement: Replacement = "oldest"
    coached_per_command: int = 0
    spec: HistogramSpec = field(default_factory=HistogramSpec)
    _cases: dict[Command, deque[_Case]] = field(init=False, repr=False)
    _coached: dict[Command, deque[_Case]] = field(init=False, repr=False)
    _serial: int = field(init=False, default=0, repr=False)
    _cache: dict[tuple[int, str], FloatArray] = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not 1 <= self.min_per_command <= self.per_command:
            raise InputError(
                f"min_per_command {self.min_per_command} must be in 1..per_command ({self.per_command})"
            )
        if self.replacement not in REPLACEMENTS:
            raise InputError(f"replacement {self.replacement!r}: use one of {', '.join(REPLACEMENTS)}")
        if self.coached_per_command < 0:
            raise InputError(f"coached_per_command {self.coached_per_command}: must be >= 0")
        self._cases = {c: deque() for c in COMMANDS}
        self._coached = {c: deque() for c in COMMANDS}

    def add(
        self, frame_bgr: ImageArray, command: Command | int, *, source: CaseSource = "demonstration"
    ) -> bool:
        """Store one case of a 640 x 480 BGR frame; False when the library did not keep it."""
        return self.add_packed(self.pack(frame_bgr), command, source=source)

    def pack(self, frame_bgr: ImageArray) -> bytes:
        """A 640 x 480 BGR frame's packed cell histograms: the costly half of `add`, which
        changes nothing, so it may run in another thread while the library takes cases."""
        return pack_cells(self.spec.cell_histograms(check_frame_size(frame_bgr)))

    def add_packed(
        self, cells: bytes, command: Command | int, *, source: CaseSource = "demonstration"
    ) -> bool:
        """Store one case packed by `pack` (an instant); False when the library did not keep it."""
        return self._append(cells, Command(command), source=source)

    def _append(
        self, cells: bytes, command: Command, serial: int | None = None,
        source: CaseSource = "demonstration",
    ) -> bool:
        if source not in CASE_SOURCES:
            raise InputError(f"source {source!r}: use one of {', '.join(CASE_SOURCES)}")
        self._serial = max(self._serial + 1, serial or 0)
        case = _Case(cells, command, self._serial, source)
        coached = source != "demonstration"
        if coached and self.coached_per_command == 0:
            return False
        bucket = (self._coached if coached else self._cases)[command]
        bucket.append(case)
        if len(bucket) > (self.coached_per_command if coached else self.per_command):
            victim = self._victim(bucket)
            del bucket[victim]
            return victim != len(bucket)
        return True

    def copy(self) -> TrainingCases:
        """A copy taken in an instant, to encode or build a table from while this library takes
        new cases (cases are immutable; the table cache is shared)."""
        other = TrainingCases(
            self.per_command, self.min_per_command, self.replacement, self.coached_per_command, self.spec
        )
        other._cases = {c: deque(q) for c, q in self._cases.items()}
        other._coached = {c: deque(q) for c, q in self._coached.items()}
        other._serial = self._serial
        other._cache = self._cache
        return other

    def _victim(self, bucket: deque[_Case]) -> int:
        """Index of the case to drop from an over-full bucket (ordered by time)."""
        if self.replacement == "first":
            return len(bucket) - 1
        if self.replacement == "oldest" or len(bucket) < 3:
            return 0
        serials = [case.serial for case in bucket]
        # the interior case whose removal leaves the smallest gap; the earliest on ties
        gaps = [serials[i + 1] - serials[i - 1] for i in range(1, len(serials) - 1)]
        return 1 + gaps.index(min(gaps))

    def __len__(self) -> int:
        return sum(len(q) for q in (*self._cases.values(), *self._coached.values()))

    @property
    def counts(self) -> tuple[int, int, int]:
        """Demonstration cases per command: (forward, left, right), each at most `per_command`."""
        f, left, right = (len(self._cases[c]) for c in COMMANDS)
        return f, left, right

    @property
    def coached_counts(self) -> tuple[int, int, int]:
        """Coached cases (corrections and approvals) kept per command: (forward, left, right)."""
        f, left, right = (len(self._coached[c]) for c in COMMANDS)
        return f, left, right

    @property
    def corrections(self) -> int:
        """Corrections kept, all commands."""
        return sum(1 for q in self._coached.values() for case in q if case.source == "correction")

    @property
    def ready(self) -> bool:
        """True once every command has at least `min_per_command` cases (evolution may start)."""
        return min(self.counts) >= self.min_per_command

    def _ordered(self) -> list[_Case]:
        every = [case for q in (*self._cases.values(), *self._coached.values()) for case in q]
        return sorted(every, key=lambda c: c.serial)

    @property
    def labels(self) -> IntArray:
        """Commands of all cases, oldest first."""
        return np.array([int(c.command) for c in self._ordered()], dtype=np.int64)

    def cells(self) -> Iterator[CellArray]:
        """The cell histograms of all cases, oldest first."""
        for case in self._ordered():
            yield unpack_cells(case.cells, self.spec)

    def encoded(self) -> list[tuple[bytes, Command]]:
        """(packed cell histograms, command) of all cases, oldest first: what persistence stores."""
        return [(c.cells, c.command) for c in self._ordered()]

    @property
    def stored_bytes(self) -> int:
        """Bytes the cases hold in memory (their packed cell histograms)."""
        return sum(len(c.cells) for c in self._ordered())

    @property
    def serials(self) -> list[int]:
        """When each case (oldest first) was stored, counted in cases: the spacing "spread" keeps."""
        return [c.serial for c in self._ordered()]

    @property
    def sources(self) -> list[CaseSource]:
        """Where each case (oldest first) came from: demonstration, correction or approval."""
        return [c.source for c in self._ordered()]

    @classmethod
    def from_encoded(
        cls,
        cases: Sequence[tuple[bytes, Command | int]],
        per_command: int = 15,
        min_per_command: int = 10,
        replacement: Replacement = "oldest",
        serials: Sequence[int] | None = None,
        sources: Sequence[str] | None = None,
        coached_per_command: int = 0,
        spec: HistogramSpec | None = None,
    ) -> TrainingCases:
        """Rebuild a library from `encoded()` output (oldest first), with its `serials` and
        `sources` if known."""
        for name, values in (("serials", serials), ("sources", sources)):
            if values is not None and len(values) != len(cases):
                raise StateError(f"{len(values)} {name} for {len(cases)} training cases")
        if sources is not None and (bad := set(sources) - set(CASE_SOURCES)):
            raise StateError(f"unknown case sources {sorted(bad)}: use {', '.join(CASE_SOURCES)}")
        library = cls(per_command, min_per_command, replacement, coached_per_command,
                      spec if spec is not None else HistogramSpec())
        for i, (packed, command) in enumerate(cases):
            try:
                unpack_cells(packed, library.spec)
            except StateError as error:
                raise StateError(f"training case {i}: {error}") from None
            library._append(
                packed,
                Command(command),
                None if serials is None else int(serials[i]),
                "demonstration" if sources is None else sources[i],  # type: ignore[arg-type]
            )
        return library

    def table(self, library: RoadLibrary, *, mirror: bool = False) -> CaseTable:
        """The compact form evolution needs; each case's integral is computed once per road library.

        `mirror` appends every case mirrored left-right with its turn label swapped (the felt
        track, the camera and the road patch are symmetric, so a left case seen in a mirror is
        a right case).
        """
        return self.packed().table(library, self._cache, mirror=mirror)

    def packed(self) -> PackedCases:
        """The cases as evolution needs them, without the library's bookkeeping (picklable,
        cheap: the packed bytes are shared, not copied)."""
        ordered = self._ordered()
        return PackedCases(
            tuple(c.cells for c in ordered),
            np.array([int(c.command) for c in ordered], dtype=np.int64),
            tuple(c.serial for c in ordered),
            self.spec,
        )


IntegralCache = dict[tuple[int, str], FloatArray]
# Per case and road library: the case's box values under one layout, and its mirror's.
ValuesCache = dict[tuple[int, str], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class CaseValues:
    """What evolution needs when it never needs the integrals again: the box values of every
    case under one layout (`RegionValues`), the labels, and the road library's fingerprint.

    For fixed regions that is 768 floats a case against 99 kB of cell integrals, which is
    what lets an evolution worker hold the roverd profile's whole library in a few MB.
    """

    values: RegionValues
    labels: IntArray
    fingerprint: str = ""

    def __len__(self) -> int:
        return int(self.labels.shape[0])


@dataclass(frozen=True)
class PackedCases:
    """Packed cell histograms, labels and serials of cases, oldest first: what an evolution
    worker is sent (it builds the table itself, so the daemon never holds one)."""

    cells: tuple[bytes, ...]
    labels: IntArray
    serials: tuple[int, ...]
    spec: HistogramSpec

    def __len__(self) -> int:
        return len(self.cells)

    def _keys(self, library: RoadLibrary, cache: dict[tuple[int, str], Any]) -> list[tuple[int, str]]:
        """Each case's cache key under `library`, after the checks both forms need; `cache` is
        pruned in place to these keys (entries of dropped cases or another road library go)."""
        if not self.cells:
            raise InputError("no training cases yet: drive in Training mode first")
        if library.spec != self.spec:
            raise InputError(
                f"library: road histograms use {library.spec} but the cases were binned with "
                f"{self.spec}; build both from the same [vision] settings"
            )
        fingerprint = library.fingerprint()
        keys = [(serial, fingerprint) for serial in self.serials]
        live = set(keys)
        for key in [key for key in cache if key not in live]:
            cache.pop(key, None)
        return keys

    def table(self, library: RoadLibrary, cache: IntegralCache, *, mirror: bool = False) -> CaseTable:
        """The CaseTable under `library`; `cache` keeps each case's integral per road library
        (keyed by serial and fingerprint) and is pruned to these cases in place."""
        keys = self._keys(library, cache)
        integrals = []
        for key, packed in zip(keys, self.cells, strict=True):
            if key not in cache:
                cache[key] = library.integrals_from_cells([unpack_cells(packed, self.spec)])[0]
            integrals.append(cache[key])
        table = CaseTable(np.stack(integrals), self.labels.copy(), keys[0][1])
        return table.with_mirrored() if mirror else table

    def values(
        self, library: RoadLibrary, layout: RegionLayout, cache: ValuesCache, *, mirror: bool = False
    ) -> CaseValues:
        """The cases' box values under `layout` (and their mirrors'), computed one case at a time
        and kept in `cache` per serial and road library; no table of integrals is ever built."""
        keys = self._keys(library, cache)
        for key, packed, label in zip(keys, self.cells, self.labels, strict=True):
            if key not in cache:
                integral = library.integrals_from_cells([unpack_cells(packed, self.spec)])
                one = np.array([label], dtype=np.int64)
                own = RegionValues(CaseTable(integral, one), layout).values[0]
                flipped = RegionValues(CaseTable(mirror_integrals(integral), one), layout).values[0]
                cache[key] = (own, flipped)
        rows = [cache[key][0] for key in keys]
        labels = self.labels.copy()
        if mirror:
            rows += [cache[key][1] for key in keys]
            labels = np.concatenate([labels, MIRRORED_COMMAND[labels]])
        return CaseValues(RegionValues.stacked(layout, rows), labels, keys[0][1])
