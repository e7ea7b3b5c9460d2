"""Training cases (frame, command): a bounded library per command, and the compact table evolution uses.

Frames are kept PNG-compressed (lossless, so histograms are unchanged). Evolution never sees
frames: it gets a CaseTable holding, per case, the cell integral image of every road
model's summed probability, from which the value of any grid box is four lookups.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from roverd.core.commands import COMMANDS, Command
from roverd.core.regions import CELL, FIXED_H, FIXED_W, GRID_H, GRID_W, TILE_H, TILE_W, RegionLayout
from roverd.core.vision import ImageArray, RoadLibrary
from roverd.errors import InputError, StateError

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class CaseTable:
    """What evolution needs of the training cases: cell integrals (C, 25, 33, k) and labels (C,)."""

    integrals: FloatArray
    labels: IntArray

    def __post_init__(self) -> None:
        if self.integrals.ndim != 4 or self.integrals.shape[1:3] != (GRID_H + 1, GRID_W + 1):
            raise InputError(
                f"integrals: expected (C, {GRID_H + 1}, {GRID_W + 1}, k), got {self.integrals.shape}"
            )
        if self.labels.shape != (self.integrals.shape[0],):
            raise InputError(f"labels: expected ({self.integrals.shape[0]},), got {self.labels.shape}")

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def box_values(self, x0: IntArray, y0: IntArray, x1: IntArray, y1: IntArray) -> FloatArray:
        """Region values (C, *shape) of cell boxes [x0, x1) x [y0, y1): mean probability, max over models."""
        i = self.integrals
        sums = i[:, y1, x1] - i[:, y0, x1] - i[:, y1, x0] + i[:, y0, x0]
        area = ((x1 - x0) * (y1 - y0) * CELL * CELL).astype(np.float32)
        return np.asarray(sums.max(axis=-1) / area, dtype=np.float32)


class RegionValues:
    """The region value of every box a layout can place, per case; a generation is one gather."""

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
    ok, buffer = cv2.imencode(".png", frame_bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise InputError("frame_bgr: OpenCV could not encode the frame as PNG")
    return bytes(buffer)


def decode_frame(data: bytes) -> ImageArray:
    """The BGR frame of PNG (or JPEG) bytes; StateError when they are not an image."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise StateError("a stored training frame is not a readable image")
    return np.asarray(image, dtype=np.uint8)


@dataclass
class _Case:
    png: bytes
    command: Command
    serial: int


Replacement = Literal["oldest", "spread"]


@dataclass
class TrainingCases:
    """Bounded per-command library of (frame, command) cases.

    When a command's 15 are full, `replacement="oldest"` (the thesis's bounded library)
    drops its oldest case. `"spread"` drops instead the case whose neighbours in time are
    closest together, so the kept cases stay spread over the whole drive: an operator
    presses forward far more often than left or right, and with "oldest" all forward
    cases end up from the last metre of road (docs/experiment.md).
    """

    per_command: int = 15
    min_per_command: int = 10
    replacement: Replacement = "oldest"
    _cases: dict[Command, deque[_Case]] = field(init=False, repr=False)
    _serial: int = field(init=False, default=0, repr=False)
    _cache: dict[tuple[int, str], FloatArray] = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not 1 <= self.min_per_command <= self.per_command:
            raise InputError(
                f"min_per_command {self.min_per_command} must be in 1..per_command ({self.per_command})"
            )
        if self.replacement not in ("oldest", "spread"):
            raise InputError(f"replacement {self.replacement!r}: use 'oldest' or 'spread'")
        self._cases = {c: deque() for c in COMMANDS}

    def add(self, frame_bgr: ImageArray, command: Command | int) -> None:
        """Store one case; frames must be 640 x 480-style BGR images on the 20 px grid."""
        if not isinstance(frame_bgr, np.ndarray) or frame_bgr.dtype != np.uint8 or frame_bgr.ndim != 3:
            raise InputError("frame_bgr: expected an H x W x 3 uint8 BGR image")
        self._append(encode_frame(frame_bgr), Command(command))

    def _append(self, png: bytes, command: Command, serial: int | None = None) -> None:
        self._serial = max(self._serial + 1, serial or 0)
        bucket = self._cases[command]
        bucket.append(_Case(png, command, self._serial))
        if len(bucket) > self.per_command:
            del bucket[self._victim(bucket)]

    def _victim(self, bucket: deque[_Case]) -> int:
        """Index of the case to drop from an over-full bucket (ordered by time)."""
        if self.replacement == "oldest" or len(bucket) < 3:
            return 0
        serials = [case.serial for case in bucket]
        # the interior case whose removal leaves the smallest gap; the earliest on ties
        gaps = [serials[i + 1] - serials[i - 1] for i in range(1, len(serials) - 1)]
        return 1 + gaps.index(min(gaps))

    def __len__(self) -> int:
        return sum(len(q) for q in self._cases.values())

    @property
    def counts(self) -> tuple[int, int, int]:
        """Cases per command: (forward, left, right)."""
        f, left, right = (len(self._cases[c]) for c in COMMANDS)
        return f, left, right

    @property
    def ready(self) -> bool:
        """True once every command has at least `min_per_command` cases (evolution may start)."""
        return min(self.counts) >= self.min_per_command

    def _ordered(self) -> list[_Case]:
        return sorted((case for q in self._cases.values() for case in q), key=lambda c: c.serial)

    @property
    def labels(self) -> IntArray:
        """Commands of all cases, oldest first."""
        return np.array([int(c.command) for c in self._ordered()], dtype=np.int64)

    def frames(self) -> Iterator[ImageArray]:
        """Decoded frames of all cases, oldest first."""
        for case in self._ordered():
            yield decode_frame(case.png)

    def encoded(self) -> list[tuple[bytes, Command]]:
        """(PNG bytes, command) of all cases, oldest first: what persistence stores."""
        return [(c.png, c.command) for c in self._ordered()]

    @property
    def serials(self) -> list[int]:
        """When each case (oldest first) was stored, counted in cases: the spacing "spread" keeps."""
        return [c.serial for c in self._ordered()]

    @classmethod
    def from_encoded(
        cls,
        cases: Sequence[tuple[bytes, Command | int]],
        per_command: int = 15,
        min_per_command: int = 10,
        replacement: Replacement = "oldest",
        serials: Sequence[int] | None = None,
    ) -> TrainingCases:
        """Rebuild a library from `encoded()` output (oldest first), with its `serials` if known."""
        if serials is not None and len(serials) != len(cases):
            raise StateError(f"{len(serials)} serials for {len(cases)} training cases")
        library = cls(per_command, min_per_command, replacement)
        for i, (png, command) in enumerate(cases):
            decode_frame(png)
            library._append(png, Command(command), None if serials is None else int(serials[i]))
        return library

    def table(self, library: RoadLibrary) -> CaseTable:
        """The compact form evolution needs; each case's integral is computed once per road library."""
        ordered = self._ordered()
        if not ordered:
            raise InputError("no training cases yet: drive in Training mode first")
        fingerprint = library.fingerprint()
        live = {(case.serial, fingerprint) for case in ordered}
        self._cache = {key: value for key, value in self._cache.items() if key in live}
        integrals = []
        for case in ordered:
            key = (case.serial, fingerprint)
            if key not in self._cache:
                self._cache[key] = library.cell_integrals([decode_frame(case.png)])[0]
            integrals.append(self._cache[key])
        return CaseTable(np.stack(integrals), self.labels)
