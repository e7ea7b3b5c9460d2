"""A case's packed cells: the sparse form round-trips any histogram array exactly, the dense
form roverd wrote before still reads, a road frame packs to far fewer bytes, and damaged
bytes are a StateError, never another exception."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roverd.bench.core import felt_track_frame
from roverd.core.case_tables import SPARSE_CELLS, pack_cells, unpack_cells
from roverd.core.regions import GRID_H, GRID_W
from roverd.core.vision import HistogramSpec
from roverd.errors import StateError

SMALL = HistogramSpec(bins=(10, 8))  # 80 bins: 61,440 values a case, quick to draw
SHAPE = (GRID_H, GRID_W, SMALL.total_bins)


def dense(cells: np.ndarray) -> bytes:
    """Packed cells as roverd wrote them before the sparse form."""
    return zlib.compress(np.ascontiguousarray(cells, dtype="<u2").tobytes(), 1)


@st.composite
def cell_arrays(draw: st.DrawFn) -> np.ndarray:
    """Histogram arrays with nonzero values at drawn places: long gaps (255 and more, the
    escape), neighbours, the first and the last value, counts up to a cell's 400 pixels."""
    size = int(np.prod(SHAPE))
    places = draw(st.lists(st.integers(0, size - 1), max_size=300, unique=True))
    places += draw(st.lists(st.sampled_from([0, 1, 254, 255, 256, 509, 510, 511, size - 1]), max_size=4))
    values = draw(st.lists(st.integers(1, 400), min_size=len(places), max_size=len(places)))
    flat = np.zeros(size, np.uint16)
    flat[places] = values
    if int(flat.sum()) > 640 * 480:
        flat[:] = np.minimum(flat, 1)
    return flat.reshape(SHAPE)


@settings(max_examples=200, deadline=None)
@given(cell_arrays())
def test_sparse_cells_round_trip_exactly(cells: np.ndarray) -> None:
    packed = pack_cells(cells)
    assert packed[:1] == SPARSE_CELLS
    back = unpack_cells(packed, SMALL)
    assert back.dtype == np.uint16 and back.shape == SHAPE
    np.testing.assert_array_equal(back, cells)
    np.testing.assert_array_equal(unpack_cells(dense(cells), SMALL), cells)  # the form before


def test_a_road_frame_packs_to_far_fewer_bytes_than_the_dense_form() -> None:
    spec = HistogramSpec()
    frames = [felt_track_frame(np.random.default_rng(seed)) for seed in range(4)]
    for frame in frames:
        cells = spec.cell_histograms(frame)
        packed = pack_cells(cells)
        assert len(packed) < 0.7 * len(dense(cells))  # 25 kB against 43 kB
        np.testing.assert_array_equal(unpack_cells(packed, spec), cells)


def test_empty_cells_pack_and_a_foreign_spec_is_named() -> None:
    zeros = np.zeros(SHAPE, np.uint16)
    np.testing.assert_array_equal(unpack_cells(pack_cells(zeros), SMALL), zeros)
    with pytest.raises(StateError, match="was \\[vision\\] changed"):
        unpack_cells(pack_cells(zeros), HistogramSpec())
    with pytest.raises(StateError, match="was \\[vision\\] changed"):
        unpack_cells(dense(zeros), HistogramSpec())


def test_a_zlib_bomb_is_refused_without_inflating_it() -> None:
    size = int(np.prod(SHAPE))
    with pytest.raises(StateError, match="inflate past"):
        unpack_cells(SPARSE_CELLS + zlib.compress(bytes(100 * size)), SMALL)
    with pytest.raises(StateError, match="inflate past"):
        unpack_cells(zlib.compress(bytes(200 * size)), SMALL)


@settings(max_examples=300, deadline=None)
@given(cell_arrays(), st.data())
def test_damaged_packed_cells_are_a_state_error_or_read_to_the_right_shape(
    cells: np.ndarray, data: st.DataObject
) -> None:
    packed = bytearray(pack_cells(cells))
    raw = bytearray(zlib.decompress(bytes(packed[1:])))
    # damage the inflated form (what a checksum-passing but wrong record would hold), or the bytes
    if data.draw(st.booleans()):
        at = data.draw(st.integers(0, len(raw) - 1))
        raw[at] ^= data.draw(st.integers(1, 255))
        cut = data.draw(st.integers(0, len(raw)))
        damaged = SPARSE_CELLS + zlib.compress(bytes(raw[:cut] if data.draw(st.booleans()) else raw))
    else:
        at = data.draw(st.integers(0, len(packed) - 1))
        packed[at] ^= data.draw(st.integers(1, 255))
        damaged = bytes(packed)
    try:
        back = unpack_cells(damaged, SMALL)
    except StateError:
        return
    assert back.shape == SHAPE and back.dtype == np.uint16
