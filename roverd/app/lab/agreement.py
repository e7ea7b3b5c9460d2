"""What of a training set is the same on every CPU, and how two records of it are compared.

On one machine the same seed gives the same story bit for bit (virtual time). On another CPU
(the rover's aarch64 against a developer's x86-64; measured under scripts/arm64-run) the
person's draws and the rover's steps through the demonstration are the same bit for bit, but
three things round differently:

- the simulator's floor raster: OpenCV's float32 cubic resize (the floor's blotches) and the
  lighting's float32 exp and matrix product take other SIMD paths, and the cast to uint8
  puts 208 of the training room's 8.1 million values one grey level apart, so a frame can
  differ in a few pixels;
- OpenCV's BGR to HSV conversion rounds a saturation that falls exactly on .5 down on x86-64
  and up on aarch64 (BGR 154, 128, 77: 127 against 128), about 1 pixel in 2,500 of a road
  patch, so a road histogram can differ by a count;
- the evolution's float32 arithmetic (OpenBLAS kernels, numpy's SIMD tanh) differs in the
  last bits, about 1e-9 of a fitness.

The genetic algorithm amplifies either into another run of the same story: other regions,
another best fitness, other coaching presses. So what the person did before a learned
controller drove (DEMONSTRATION) must agree exactly, and what was learned is compared as a
learning result, within a tolerance stated where it is compared.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

# The demonstration: Train Vision and Training, driven by the person before any learned
# controller drives, and when evolution started (a count of cases). Integers and names.
DEMONSTRATION = ("road_samples", "case_counts", "teacher_steps", "demonstration_presses",
                 "demonstration_taps", "hands", "evolution_started_at")


def demonstration(record: Mapping[str, Any]) -> dict[str, Any]:
    """The DEMONSTRATION fields of a `roverd sim --json` record (a missing one: KeyError)."""
    return {name: record[name] for name in DEMONSTRATION}


def disagreements(
    ours: object, theirs: object, *, rel_tol: float = 0.0, abs_tol: float = 0.0, at: str = ""
) -> list[str]:
    """Every place where two JSON-like values (mappings, sequences, numbers, strings,
    booleans, None) disagree, as 'path: ours != theirs'; [] when they agree. Integers,
    strings, booleans and None must be equal (and of one type); a float agrees with a
    number when math.isclose(rel_tol, abs_tol) says so (both 0: equal)."""
    where = at or "(the whole)"
    if isinstance(ours, Mapping) and isinstance(theirs, Mapping):
        found: list[str] = []
        for name in sorted(set(ours) | set(theirs), key=str):
            if name not in ours or name not in theirs:
                found.append(f"{at}.{name}: only in {'ours' if name in ours else 'theirs'}")
            else:
                found += disagreements(ours[name], theirs[name], rel_tol=rel_tol, abs_tol=abs_tol,
                                       at=f"{at}.{name}" if at else str(name))
        return found
    if _is_list(ours) and _is_list(theirs):
        assert isinstance(ours, Sequence) and isinstance(theirs, Sequence)
        if len(ours) != len(theirs):
            return [f"{where}: {len(ours)} items != {len(theirs)}"]
        found = []
        for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
            found += disagreements(a, b, rel_tol=rel_tol, abs_tol=abs_tol, at=f"{at}[{i}]")
        return found
    if isinstance(ours, float) or isinstance(theirs, float):
        if _is_number(ours) and _is_number(theirs) and math.isclose(
                float(ours), float(theirs), rel_tol=rel_tol, abs_tol=abs_tol):  # type: ignore[arg-type]
            return []
        return [f"{where}: {ours!r} != {theirs!r}"]
    if type(ours) is not type(theirs) or ours != theirs:
        return [f"{where}: {ours!r} != {theirs!r}"]
    return []


def _is_list(value: object) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, str | bytes)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
