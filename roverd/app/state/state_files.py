"""The state files' formats: names, versions, and the bytes of each (npz with a JSON meta
record, or JSON), written by roverd.app.state.persistence's StateStore."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, StrictInt, model_validator

from roverd.core.remote import BleAddress
from roverd.errors import RoverError, StateError

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases
    from roverd.core.vision import HistogramSpec, RoadLibrary
    from roverd.ports import CameraSettings

LIBRARY_FILE = "road_library.npz"
CASES_FILE = "cases.base"  # the training cases as framed records (roverd.app.state.case_records)
LEGACY_CASES_FILE = "cases.npz"  # versions 1 and 2 of the case file: read, replaced at the next save
CASES_JOURNAL_FILE = "cases.journal"  # the cases added and dropped since cases.base was written
CONTROLLER_FILE = "controller.json"
HISTORY_FILE = "history.json"
LINEAGE_FILE = "lineage.npz"  # the evolution lineage: its GA state, seed and budget
FORMAT_VERSION = 1
# cases.npz (LEGACY_CASES_FILE): version 2 holds each case's packed cell histograms
# (roverd.core.cases) with the histogram spec and each case's source, and (optional) each
# case's thumbnail and the serials excluded from evolution; version 1 held PNG frames. Both
# are still read; a flipped bit in one loses the whole file, so cases.base (version 3,
# roverd.app.state.case_records) replaced them: one record per case.
CASES_VERSION = 2
HISTORY_LIMIT = 5000  # best-fitness points kept; a long session is thinned, never unbounded
# history.json: version 2 is JSON lines, the whole history on the first line and what each
# save added on the lines after it; version 1 (one JSON object) is still read.
HISTORY_VERSION = 2
PAIRED_BOXES_FILE = "ble_boxes.json"  # the BLE button boxes allowed to connect (paired_boxes.py)
PAIRED_BOXES_LIMIT = 16  # paired boxes at most
LOCK_FILE = "roverd.lock"  # held (flock) by the daemon of this state directory, with its pid



def meta_array(meta: dict[str, Any]) -> np.ndarray[Any, np.dtype[np.uint8]]:
    """The JSON meta record of a state file as a uint8 array."""
    return np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)


def npz_bytes(arrays: dict[str, np.ndarray[Any, Any]]) -> bytes:
    """The npz archive of `arrays` as bytes."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    return buffer.getvalue()


def read_npz(
    path: Path, kind: str, versions: tuple[int, ...] = (FORMAT_VERSION,)
) -> tuple[dict[str, Any], dict[str, np.ndarray[Any, Any]]]:
    """The meta record and arrays of a state file of `kind`; StateError naming what is wrong."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise StateError(f"not a readable npz archive ({error})") from None
    if "meta" not in arrays:
        raise StateError("no meta record; not written by roverd")
    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise StateError(f"meta record unreadable ({error})") from None
    if not isinstance(meta, dict) or meta.get("format") != kind:
        raise StateError(f"meta format is not {kind!r}")
    if meta.get("version") not in versions:
        raise StateError(
            f"format version {meta.get('version')!r} is not {' or '.join(map(str, versions))} "
            "(written by another roverd version)"
        )
    return meta, arrays


def stored_spec(meta: dict[str, Any], what: str) -> HistogramSpec:
    """The histogram spec a state file was written with; StateError naming `what`."""
    from roverd.core.vision import HistogramSpec

    try:
        return HistogramSpec.from_dict(meta["spec"])
    except (KeyError, TypeError, ValueError, RoverError) as error:
        raise StateError(f"{what} unreadable ({error})") from None


def encode_library(library: RoadLibrary, camera: CameraSettings | None = None) -> bytes:
    """The npz bytes of a road library, with the camera settings its newest sample was taken
    under (`camera`; a file without them, as before they were recorded, is still read)."""
    meta: dict[str, Any] = {
        "format": "roverd.road_library",
        "version": FORMAT_VERSION,
        "spec": library.spec.to_dict(),
        "capacity": library.capacity,
    }
    if camera is not None:
        meta["camera"] = camera.to_dict()
    return npz_bytes({"meta": meta_array(meta), "histograms": library.histograms})


def _concatenated(parts: Sequence[bytes]) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """The parts as one uint8 blob and the offsets of each (len(parts) + 1)."""
    sizes = np.array([len(part) for part in parts], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    return np.frombuffer(b"".join(parts), dtype=np.uint8), offsets


def encode_cases(
    encoded: list[tuple[bytes, int]],
    serials: list[int] | None = None,
    sources: Sequence[str] | None = None,
    spec: HistogramSpec | None = None,
    extra: dict[str, Any] | None = None,
    thumbnails: Sequence[bytes] | None = None,
    excluded: Sequence[int] = (),
) -> bytes:
    """The npz bytes of training cases given as (packed cell histograms, command), oldest
    first; when each was stored (`serials`, so the "spread" replacement survives a restart),
    where it came from (`sources`), the histogram spec the cells were binned with, each
    case's JPEG thumbnail and the serials `excluded` from evolution. `extra`: more meta fields
    (the journal's base token)."""
    from roverd.core.vision import HistogramSpec

    blob, offsets = _concatenated([packed for packed, _ in encoded])
    commands = np.array([int(command) for _, command in encoded], dtype=np.int8)
    meta = {
        "format": "roverd.cases",
        "version": CASES_VERSION,
        "count": len(encoded),
        "spec": (spec if spec is not None else HistogramSpec()).to_dict(),
        "sources": list(sources) if sources is not None else ["demonstration"] * len(encoded),
        **({"excluded": sorted(int(s) for s in excluded)} if excluded else {}),
        **(extra or {}),
    }
    arrays: dict[str, np.ndarray[Any, Any]] = {
        "meta": meta_array(meta),
        "cells": blob,
        "offsets": offsets,
        "commands": commands,
    }
    if serials is not None:
        arrays["serials"] = np.array(serials, dtype=np.int64)
    if thumbnails is not None:
        if len(thumbnails) != len(encoded):
            raise StateError(f"{len(thumbnails)} thumbnails for {len(encoded)} training cases")
        arrays["thumbnails"], arrays["thumbnail_offsets"] = _concatenated(thumbnails)
    return npz_bytes(arrays)


class SwapModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    generation: StrictInt = Field(ge=0)
    fitness: FiniteFloat
    t: FiniteFloat


class HistoryModel(BaseModel):
    """history.json version 1 as restore accepts it: a bad field is quarantined, never a
    later crash."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["roverd.history"]
    version: Literal[1]
    fitness: list[FiniteFloat] = []
    swaps: list[SwapModel] = []


class HistoryAdded(BaseModel):
    """A line a save appended to history.json: the curve's new points, or new hot swaps."""

    model_config = ConfigDict(extra="forbid")
    generations: list[Annotated[StrictInt, Field(ge=1)]] = []
    fitness: list[FiniteFloat] = []
    swaps: list[SwapModel] = []

    @model_validator(mode="after")
    def _paired(self) -> HistoryAdded:
        if len(self.generations) != len(self.fitness):
            raise ValueError(f"{len(self.generations)} generations for {len(self.fitness)} fitness values")
        return self


class HistoryHeader(HistoryAdded):
    """The first line of history.json version 2: the whole history when it was last written in
    full (the lineage, the curve's stride between kept generations, its points, the swaps)."""

    format: Literal["roverd.history"]
    version: Literal[2]
    lineage: str = ""
    stride: StrictInt = Field(1, ge=1)


class PairedBoxModel(BaseModel):
    """One paired BLE button box: its address and, for people, the name it advertised."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    address: BleAddress
    name: str = Field("", max_length=64)


class PairedBoxesModel(BaseModel):
    """ble_boxes.json (version 1): the addresses of the BLE button boxes allowed to connect."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["roverd.ble_boxes"] = "roverd.ble_boxes"
    version: Literal[1] = 1
    boxes: list[PairedBoxModel] = Field(default_factory=list, max_length=PAIRED_BOXES_LIMIT)

    @model_validator(mode="after")
    def _distinct(self) -> PairedBoxesModel:
        addresses = [box.address for box in self.boxes]
        if len(set(addresses)) != len(addresses):
            raise ValueError("an address is listed twice")
        return self


@dataclass(frozen=True)
class Appended:
    """Bytes to add at the end of an append-only state file (history.json) instead of
    replacing it; `file`: another file than the one saved (the case base's journal)."""

    data: bytes
    file: str | None = None


@dataclass(frozen=True)
class Streamed:
    """A whole file's bytes made piece by piece as it is written (a compaction's cases.base), so
    the file is never held in memory at once: `pieces` makes them, `size` is their length."""

    pieces: Callable[[], Iterator[bytes]]
    size: int

    def __len__(self) -> int:
        return self.size

    def __iter__(self) -> Iterator[bytes]:
        return self.pieces()


@dataclass(frozen=True)
class Rewritten:
    """Whole files to replace, one after the other (cases.base, then its fresh journal), and
    files these replace, removed once they are written (an older cases.npz)."""

    files: tuple[tuple[str, bytes | Streamed], ...]
    removed: tuple[str, ...] = ()


@dataclass(frozen=True)
class SetAside:
    """Move the file aside (`<name>.set-aside-<time>`, never deleted) because of `reason`, then
    write `then` in its place (None: leave no file there)."""

    reason: str
    then: bytes | None = None


def encode_training_cases(cases: TrainingCases, token: str = "", compactions: int = 0) -> bytes:
    """The cases.base bytes of a whole case library: every case with its serial, source,
    thumbnail, exclusion and spec (`token`: the journal base it names; "" for none, so no
    journal extends it)."""
    from roverd.app.state.case_records import encode_base, library_cases

    return encode_base(library_cases(cases), cases.spec.to_dict(), token, compactions,
                       sorted(cases.excluded_serials))


def encode_legacy_training_cases(cases: TrainingCases) -> bytes:
    """The cases.npz (version 2) bytes of a whole case library, as roverd wrote it before
    cases.base: for tests and the bench of what an older state directory holds."""
    encoded = [(cells, int(command)) for cells, command in cases.encoded()]
    return encode_cases(encoded, cases.serials, cases.sources, cases.spec,
                        thumbnails=cases.thumbnails, excluded=sorted(cases.excluded_serials))


# --------------------------------------------------------------------------- the store
