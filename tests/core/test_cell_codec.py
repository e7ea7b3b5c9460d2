"""A case's packed cells: the sparse form round-trips any histogram array exactly, the dense
form roverd wrote before still reads, a road frame packs to far fewer bytes, and damaged
bytes are a StateError, never another exception."""

from __future__ import annotations

import struct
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
        assert len(packed) < 0.6 * len(dense(cells))  # 21 kB against 43 kB
        np.testing.assert_array_equal(unpack_cells(packed, spec), cells)


def test_empty_cells_pack_and_a_foreign_spec_is_named() -> None:
    zeros = np.zeros(SHAPE, np.uint16)
    np.testing.assert_array_equal(unpack_cells(pack_cells(zeros), SMALL), zeros)
    with pytest.raises(StateError, match="was \\[vision\\] changed"):
        unpack_cells(pack_cells(zeros), HistogramSpec())
    with pytest.raises(StateError, match="was \\[vision\\] changed"):
        unpack_cells(dense(zeros), HistogramSpec())


def streams(packed: bytes) -> tuple[tuple[int, ...], bytes, bytes]:
    """The head, the gaps' inflated stream and the values' of sparse packed cells."""
    head = struct.unpack_from("<IIIII", packed, 1)
    at = 1 + struct.calcsize("<IIIII")
    return head, zlib.decompress(packed[at : at + head[4]]), zlib.decompress(packed[at + head[4] :])


def packed_of(head: tuple[int, ...], gaps: bytes, values: bytes) -> bytes:
    """Sparse packed cells of a head (its stream length set anew) and inflated streams."""
    places = zlib.compress(gaps, 1)
    return SPARSE_CELLS + struct.pack("<IIIII", *head[:4], len(places)) + places + zlib.compress(values, 1)


def test_the_streams_are_what_the_head_says() -> None:
    cells = np.zeros(SHAPE, np.uint16)
    flat = cells.reshape(-1)
    flat[[3, 3 + 300, 3 + 301]] = [5, 400, 255]  # a long gap, then a large value and one of 255
    head, gaps, values = streams(pack_cells(cells))
    assert head[:4] == (flat.size, 3, 1, 2)
    assert gaps == bytes([4, 255, 1]) + struct.pack("<I", 300)
    assert values == bytes([5, 255, 255]) + struct.pack("<HH", 400, 255)
    assert packed_of(head, gaps, values) == pack_cells(cells)


def test_a_zlib_bomb_is_refused_without_inflating_it() -> None:
    size = int(np.prod(SHAPE))
    bomb = zlib.compress(bytes(100 * size))
    head = struct.pack("<IIIII", size, 100, 0, 0, len(bomb))
    with pytest.raises(StateError, match="inflate past"):
        unpack_cells(SPARSE_CELLS + head + bomb + zlib.compress(bytes(100)), SMALL)
    with pytest.raises(StateError, match="inflate past"):
        unpack_cells(zlib.compress(bytes(200 * size)), SMALL)


@settings(max_examples=300, deadline=None)
@given(cell_arrays(), st.data())
def test_damaged_packed_cells_are_a_state_error_or_read_to_the_right_shape(
    cells: np.ndarray, data: st.DataObject
) -> None:
    packed = pack_cells(cells)
    head, gaps, values = streams(packed)
    kind = data.draw(st.sampled_from(["bytes", "head", "gaps", "values"]))
    if kind == "bytes":
        damaged = bytearray(packed)
        damaged[data.draw(st.integers(0, len(packed) - 1))] ^= data.draw(st.integers(1, 255))
        damaged = damaged[: data.draw(st.integers(0, len(damaged)))] if data.draw(st.booleans()) else damaged
    elif kind == "head":
        edited = list(head)
        edited[data.draw(st.integers(0, 3))] = data.draw(st.integers(0, 2**32 - 1))
        damaged = bytearray(packed_of(tuple(edited), gaps, values))
    else:  # a stream that inflates but does not say what the head says
        stream = bytearray(gaps if kind == "gaps" else values)
        if stream and data.draw(st.booleans()):
            stream[data.draw(st.integers(0, len(stream) - 1))] ^= data.draw(st.integers(1, 255))
        else:
            stream = stream[: data.draw(st.integers(0, len(stream)))] + bytes(data.draw(st.integers(0, 3)))
        damaged = bytearray(packed_of(head, bytes(stream), values) if kind == "gaps"
                            else packed_of(head, gaps, bytes(stream)))
    try:
        back = unpack_cells(bytes(damaged), SMALL)
    except StateError:
        return
    assert back.shape == SHAPE and back.dtype == np.uint16
