"""The 20 px grid, static tiles, fixed and variable boxes, clipping and coverage."""

from __future__ import annotations

import numpy as np
import pytest

from roverd.core.regions import (
    RegionLayout,
    clip_boxes,
    coverage,
    fixed_boxes,
    middle_third_share,
    static_tiles,
    variable_boxes,
)
from roverd.errors import InputError


def test_static_tiles_cover_frame_exactly_once() -> None:
    tiles = static_tiles()
    assert tiles.shape == (32, 4)
    assert set((tiles[:, 2] - tiles[:, 0]).tolist()) == {80}
    assert set((tiles[:, 3] - tiles[:, 1]).tolist()) == {120}
    mask = np.zeros((480, 640), int)
    for x0, y0, x1, y1 in tiles:
        mask[y0:y1, x0:x1] += 1
    assert mask.min() == mask.max() == 1
    assert coverage(tiles) == 1.0


def test_fixed_boxes_are_120_by_80_clipped_at_the_edge() -> None:
    boxes = fixed_boxes([[0, 0], [31, 23], [28, 20], [40, -3]])
    assert boxes.tolist() == [
        [0, 0, 120, 80],
        [620, 460, 640, 480],
        [560, 400, 640, 480],
        [620, 0, 640, 80],  # clamped onto the grid first
    ]


def test_variable_boxes_span_at_least_one_cell() -> None:
    boxes = variable_boxes([[5, 6], [5, 6], [10, 2], [3, 8]])
    assert boxes.tolist() == [[100, 120, 120, 140], [60, 40, 220, 180]]
    with pytest.raises(InputError, match="even number"):
        variable_boxes([[1, 1]])


def test_coverage_counts_the_union_once() -> None:
    same = fixed_boxes([[0, 0], [0, 0]])
    assert coverage(same) == pytest.approx(120 * 80 / (640 * 480))
    ten = fixed_boxes([[i * 3, 10] for i in range(10)])
    assert 0 < coverage(ten) < 10 * 120 * 80 / (640 * 480)


def test_middle_third_share_is_the_middle_horizontal_strip() -> None:
    assert middle_third_share([[0, 160, 640, 320]]) == pytest.approx(1.0)
    assert middle_third_share([[0, 0, 100, 100]]) == 0.0
    assert middle_third_share([[300, 0, 310, 480]]) == pytest.approx(1 / 3)
    assert middle_third_share([[0, 0, 10, 160], [0, 200, 10, 240]]) == pytest.approx(40 / 200)


def test_clip_rejects_zero_area_and_names_the_box() -> None:
    with pytest.raises(InputError, match=r"boxes\[1\]"):
        clip_boxes(np.array([[0, 0, 5, 5], [640, 0, 700, 10]]))


@pytest.mark.parametrize(
    ("name", "kind", "n", "genes"),
    [("static32", "static", 32, 0), ("fixed10", "fixed", 10, 20), ("variable10", "variable", 10, 40)],
)
def test_layout_parse(name: str, kind: str, n: int, genes: int) -> None:
    layout = RegionLayout.parse(name)
    assert (layout.kind, layout.n, layout.n_coord_genes, layout.name) == (kind, n, genes, name)
    coords = layout.random_coords(np.random.default_rng(0), 5)
    assert coords.shape == (5, genes)
    if genes:
        assert layout.boxes(coords[0]).shape == (n, 4)


@pytest.mark.parametrize("name", ["static10", "fixed0", "blobs3", "fixed", "variable99"])
def test_layout_parse_rejects(name: str) -> None:
    with pytest.raises(InputError):
        RegionLayout.parse(name)
