"""Case tables: what evolution computes from the stored cases, and the packed form it is sent.

`pack_cells`/`unpack_cells` are a case's stored form (its 20 px cells' colour histograms,
sparse and zlib-compressed). A `CaseTable` holds per case the cell integral image of every road
model's summed probability, from which the value of any grid box is four lookups;
`RegionValues` holds every box value a layout can place; `PackedCases` is what an
evolution worker is sent, and `CaseValues` what it keeps (box values only).
"""

from __future__ import annotations

import functools
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from roverd.core.commands import Command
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
from roverd.core.vision import HistogramSpec, RoadLibrary
from roverd.errors import InputError, StateError

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]

# Cases per slice when the value of every box is computed: keeps the (cases, boxes, models)
# scratch near 3 MB for the 768 fixed placements and 30 road models.
BOX_CHUNK = 32
# Mirroring a frame left-right swaps the two turn commands: (forward, left, right) -> (F, R, L).
MIRRORED_COMMAND = np.array([int(Command.FORWARD), int(Command.RIGHT), int(Command.LEFT)], dtype=np.int64)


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

    @functools.cached_property
    def _by_box(self) -> FloatArray:
        """A fixed or static layout's values box by box, (boxes, C): C x 4 bytes a box, made once."""
        return np.ascontiguousarray(self.values.T)

    @staticmethod
    def _grid_points(coords: npt.ArrayLike) -> tuple[IntArray, IntArray]:
        """The grid cells (x, y), each (P, points), that a population's coordinate genes name."""
        c = np.rint(np.asarray(coords)).astype(np.int64)
        pts = c.reshape(c.shape[0], -1, 2)
        return np.clip(pts[..., 0], 0, GRID_W - 1), np.clip(pts[..., 1], 0, GRID_H - 1)

    def _variable_values(self, xs: IntArray, ys: IntArray) -> FloatArray:
        """A variable layout's values (C, P, n) of the rectangles between each pair of points."""
        xa, xb = xs[:, 0::2], xs[:, 1::2]
        ya, yb = ys[:, 0::2], ys[:, 1::2]
        xi = self._xpair[np.minimum(xa, xb), np.maximum(xa, xb) + 1]
        yi = self._ypair[np.minimum(ya, yb), np.maximum(ya, yb) + 1]
        gathered: FloatArray = self.values[:, yi, xi]
        return gathered

    def columns(self, coords: npt.ArrayLike, out: FloatArray | None = None) -> FloatArray:
        """`inputs` laid out by column for `forward_columns`: (P, n, C), or (n, C) for the static
        layout, whose inputs every net shares; a fixed layout's are gathered into `out` when
        it is given (and of their shape)."""
        if self.layout.kind == "static":
            return self._by_box
        xs, ys = self._grid_points(coords)
        if self.layout.kind == "variable":
            return np.ascontiguousarray(self._variable_values(xs, ys).transpose(1, 2, 0))
        by_box, boxes = self._by_box, ys * GRID_W + xs
        if out is None or out.shape != (*boxes.shape, by_box.shape[1]):
            out = np.empty((*boxes.shape, by_box.shape[1]), dtype=by_box.dtype)
        gathered: FloatArray = np.take(by_box, boxes, axis=0, out=out, mode="clip")  # in range already
        return gathered

    def inputs(self, coords: npt.ArrayLike) -> FloatArray:
        """Net inputs (P, C, n) for a population's coordinate genes (P, n_coord_genes)."""
        if self.layout.kind == "static":
            p = np.asarray(coords).shape[0]
            return np.broadcast_to(self.values[None], (p, *self.values.shape))
        xs, ys = self._grid_points(coords)
        if self.layout.kind == "fixed":
            gathered = self.values[:, ys * GRID_W + xs]  # (C, P, n)
        else:
            gathered = self._variable_values(xs, ys)
        return np.ascontiguousarray(gathered.transpose(1, 0, 2))


CellArray = npt.NDArray[np.uint16]


SPARSE_CELLS = b"\x01"
"""The first byte of packed cells in the sparse form (`pack_cells`). The dense form that
roverd wrote before, the whole array zlib-compressed, starts with zlib's own 0x78."""
MAX_BINS_RATIO = 64  # dense cells of a spec with up to this many times the bins are named as such
# values in the array, nonzero ones, gaps of 255 and more, values of 255 and more; the size of
# the gaps' zlib stream
_SPARSE_HEAD = struct.Struct("<IIIII")
_ESCAPE = 255  # a gap or value this large or larger: the byte says so, the next long one is it


def _escaped(numbers: npt.NDArray[np.int64], long: str) -> tuple[bytes, bytes]:
    """`numbers` as one byte each, `_ESCAPE` for the long ones, which follow as `long`."""
    return (np.minimum(numbers, _ESCAPE).astype(np.uint8).tobytes(),
            numbers[numbers >= _ESCAPE].astype(long).tobytes())


def pack_cells(cells: CellArray) -> bytes:
    """Compressed bytes of a case's cell histograms, sparse: `SPARSE_CELLS`, a head (the
    array's size, its nonzero count, the counts of long gaps and large values, the gap
    stream's length), then two fast zlib streams, the gap before each nonzero value and the
    values, each a byte (`_ESCAPE`: the next of the long gaps, four bytes each, or of the
    large values, two bytes each, that follow). A road frame's cells are 97 % zeros and the
    counts small: 21 kB a case instead of 43 kB as the dense array (the form before, still
    read), packed as fast."""
    flat = np.ascontiguousarray(cells, dtype="<u2").ravel()
    at = np.flatnonzero(flat)
    gaps, long_gaps = _escaped(np.diff(at, prepend=-1), "<u4")
    values, large = _escaped(flat[at].astype(np.int64), "<u2")
    places = zlib.compress(gaps + long_gaps, 1)
    head = _SPARSE_HEAD.pack(flat.size, at.size, len(long_gaps) // 4, len(large) // 2, len(places))
    return SPARSE_CELLS + head + places + zlib.compress(values + large, 1)


def _inflate(data: bytes, limit: int) -> bytes:
    """zlib data inflated to at most `limit` bytes (StateError when not zlib, longer, or with
    bytes after its end)."""
    inflate = zlib.decompressobj()
    try:
        raw = inflate.decompress(data, limit + 1)
    except zlib.error as error:
        raise StateError(f"stored cell histograms are not zlib data ({error})") from None
    if len(raw) > limit or not inflate.eof or inflate.unused_data:
        raise StateError("stored cell histograms inflate past the size of their cells")
    return raw


def _unescaped(raw: bytes, n: int, n_long: int, long: str, smallest: int) -> npt.NDArray[np.int64]:
    """The `n` numbers of `_escaped` bytes (`raw`: the bytes, then the `n_long` long ones)."""
    if len(raw) != n + n_long * np.dtype(long).itemsize:
        raise StateError("stored cell histograms: their counts do not fit their bytes")
    numbers = np.frombuffer(raw, np.uint8, n).astype(np.int64)
    escaped = numbers == _ESCAPE
    long_ones = np.frombuffer(raw, long, n_long, n).astype(np.int64)
    if int(escaped.sum()) != n_long or (n_long and int(long_ones.min()) < _ESCAPE) or (
            n and int(numbers.min()) < smallest):
        raise StateError("stored cell histograms: their gaps or values do not read")
    numbers[escaped] = long_ones
    return numbers


def _sparse_values(data: bytes, size: int, hint: str) -> npt.NDArray[np.uint16]:
    """The flat cell array of sparse packed cells (`pack_cells`, after its first byte) of
    `size` values (`hint`: what that size is, for the error)."""
    if len(data) < _SPARSE_HEAD.size:
        raise StateError("stored cell histograms are cut short")
    stored, n, n_long, n_large, gap_bytes = _SPARSE_HEAD.unpack_from(data)
    if stored != size:
        raise StateError(f"stored cell histograms hold {stored} values, not the {size} of {hint}")
    if n > size or n_long > n or n_large > n or _SPARSE_HEAD.size + gap_bytes > len(data):
        raise StateError("stored cell histograms: their counts do not fit their bytes")
    at = _SPARSE_HEAD.size
    gaps = _unescaped(_inflate(data[at : at + gap_bytes], n + 4 * n_long), n, n_long, "<u4", 1)
    values = _unescaped(_inflate(data[at + gap_bytes :], n + 2 * n_large), n, n_large, "<u2", 1)
    places = np.cumsum(gaps) - 1
    if n and int(places[-1]) >= size:
        raise StateError("stored cell histograms: a value lies past the end of the cells")
    flat = np.zeros(size, np.uint16)
    flat[places] = values
    return flat


def unpack_cells(data: bytes, spec: HistogramSpec) -> CellArray:
    """The (24, 32, bins) cell histograms of `pack_cells` bytes, sparse or dense (as roverd
    wrote them before); StateError when they do not fit."""
    shape = (GRID_H, GRID_W, spec.total_bins)
    size = GRID_H * GRID_W * spec.total_bins
    hint = f"{shape[0]} x {shape[1]} cells x {shape[2]} bins ({spec}); was [vision] changed?"
    if data[:1] == SPARSE_CELLS:
        cells = _sparse_values(data[1:], size, hint).reshape(shape)
    else:
        raw = _inflate(data, 2 * size * MAX_BINS_RATIO)  # another spec's, named below
        if len(raw) != 2 * size:
            raise StateError(f"stored cell histograms hold {len(raw)} bytes, not the {2 * size} of {hint}")
        cells = np.frombuffer(raw, dtype="<u2").reshape(shape).astype(np.uint16)
    if int(cells.sum(dtype=np.int64)) > FRAME_W * FRAME_H:
        raise StateError("stored cell histograms count more pixels than a frame has")
    return cells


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

    def _keys(
        self, library: RoadLibrary, cache: dict[tuple[int, str], Any], scope: str = "",
        contents: Sequence[int] | None = None,
    ) -> list[tuple[int, str]]:
        """Each case's cache key under `library` (and `scope`: what else the cached value
        depends on; `contents`: each case's checksum, so a case of another story that has the
        same serial is never taken for this one), after the checks both forms need; `cache` is
        pruned in place to these keys (entries of dropped cases, another road library or
        another scope go)."""
        if not self.cells:
            raise InputError("no training cases yet: drive in Training mode first")
        if library.spec != self.spec:
            raise InputError(
                f"library: road histograms use {library.spec} but the cases were binned with "
                f"{self.spec}; build both from the same [vision] settings"
            )
        fingerprint = library.fingerprint() + scope
        if contents is None:
            keys = [(serial, fingerprint) for serial in self.serials]
        else:
            keys = [(serial, f"{fingerprint}#{crc:08x}")
                    for serial, crc in zip(self.serials, contents, strict=True)]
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
        self, library: RoadLibrary, layout: RegionLayout, cache: ValuesCache, *, mirror: bool = False,
        contents: Sequence[int] | None = None,
    ) -> CaseValues:
        """The cases' box values under `layout` (and their mirrors'), computed one case at a time
        and kept in `cache` per serial, road library and layout (a process that evolves one
        layout after another, as an experiment's worker does, must not take one layout's
        values for another's), and per case content when `contents` gives each case's
        checksum (a worker that evolves one story after another numbers other cases the
        same); no table of integrals is ever built."""
        keys = self._keys(library, cache, scope=f"/{layout.name}", contents=contents)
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
        return CaseValues(RegionValues.stacked(layout, rows), labels, library.fingerprint())
