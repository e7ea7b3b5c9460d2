"""roverd.app.lab.agreement: counts and names compared exactly, floats within the tolerance given."""

from __future__ import annotations

import pytest

from roverd.app.lab.agreement import DEMONSTRATION, demonstration, disagreements

RECORD = {"case_counts": [25, 25, 25], "hands": "touch", "best_fitness": 0.381, "laps": [{"decisions": 188}],
          "road_samples": 30, "teacher_steps": 397, "demonstration_presses": 120, "demonstration_taps": 64,
          "evolution_started_at": 41}


def test_equal_records_agree_and_each_difference_is_named_by_its_path() -> None:
    assert disagreements(RECORD, dict(RECORD)) == []
    other = {**RECORD, "case_counts": [25, 24, 25], "laps": [{"decisions": 193}], "hands": "two"}
    assert disagreements(RECORD, other, rel_tol=1.0) == [
        "case_counts[1]: 25 != 24", "hands: 'touch' != 'two'", "laps[0].decisions: 188 != 193"]
    assert disagreements({"a": 1}, {"b": 1}) == [".a: only in ours", ".b: only in theirs"]
    assert disagreements([1, 2], [1, 2, 3]) == ["(the whole): 2 items != 3"]


def test_floats_agree_within_the_tolerance_and_integers_never_bend() -> None:
    assert disagreements({"f": 0.381}, {"f": 0.417}) == ["f: 0.381 != 0.417"]  # no tolerance: equal
    assert disagreements({"f": 0.381}, {"f": 0.417}, abs_tol=0.05) == []
    assert disagreements({"f": 1.0}, {"f": 1.0 + 1e-10}, rel_tol=1e-9) == []
    assert disagreements({"n": 12}, {"n": 11}, rel_tol=0.5, abs_tol=5) == ["n: 12 != 11"]
    assert disagreements({"n": True}, {"n": 1}) == ["n: True != 1"]  # a flag is not a count
    assert disagreements({"f": 1.0}, {"f": "1.0"}, abs_tol=1) == ["f: 1.0 != '1.0'"]


def test_the_demonstration_is_the_persons_part_only() -> None:
    assert set(demonstration(RECORD)) == set(DEMONSTRATION)
    assert "best_fitness" not in DEMONSTRATION and "corners_passed" not in DEMONSTRATION
    with pytest.raises(KeyError):
        demonstration({"case_counts": [1, 1, 1]})
