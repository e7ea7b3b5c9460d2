"""The worker side of evolution: chunk jobs, their results, and `run_chunk`, which a process
pool (the daemon) or an inline executor (the simulator, tests) runs.

A job carries the lineage's whole `EvolutionState`, and its result the next one: the lineage
lives with the daemon, which saves it, never in the worker. The worker keeps only a cache,
the box values of the newest case snapshot, so a chunk without new cases costs no rebuild; a
fresh worker answers `needs_data` and is sent the snapshot again.

New cases reach a worker that holds the previous snapshot as a `CaseDelta`: the new cases'
packed cells, the rest named by their place in the snapshot it holds, about 21 kB a case
against the whole library's 5-7 MB. The delta names the fingerprint of the snapshot it
extends and of the one it makes (`snapshot_fingerprint`: serials, labels, each case's CRC-32,
the road models); a worker that holds another, or rebuilds another, answers `needs_data`
and is sent the whole snapshot. A whole snapshot bigger than `PART_BYTES` of cells goes to a
pool worker in parts (`in_parts`, `hold_part`), each one pickled message.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import threading
import time
import zlib
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from roverd.core.cases import CaseValues, PackedCases, TrainingCases, ValuesCache
    from roverd.core.confidence import Familiar
    from roverd.core.controller import Controller
    from roverd.core.evolve import EvolutionState, GAParams
    from roverd.core.regions import RegionLayout
    from roverd.core.vision import RoadLibrary

T = TypeVar("T")


@dataclass(frozen=True)
class CaseSnapshot:
    """The training data of one moment as the worker needs it: the packed cases, the road models.

    The worker computes the box values itself (and keeps each case's between snapshots), so
    the daemon never holds a case table: its memory stays the packed cases.
    """

    version: int
    cases: PackedCases
    spec: dict[str, Any]
    histograms: npt.NDArray[np.float32]
    capacity: int
    mirror: bool = False  # the worker appends the mirrored cases

    def values(
        self, layout: RegionLayout, cache: ValuesCache | None = None, contents: Sequence[int] | None = None
    ) -> tuple[CaseValues, RoadLibrary]:
        """The cases' box values under `layout` (mirrors added when asked) and the road
        library they were computed with; `cache` keeps each case's values between snapshots,
        by serial and, given each case's checksum (`contents`), by content."""
        from roverd.core.vision import HistogramSpec, RoadLibrary

        spec = HistogramSpec.from_dict(self.spec)
        library = RoadLibrary.from_histograms(spec, self.histograms, self.capacity)
        values = self.cases.values(library, layout, cache if cache is not None else {}, mirror=self.mirror,
                                   contents=contents)
        return values, library


def snapshot_of(
    version: int, cases: TrainingCases, library: RoadLibrary, mirror: bool = False
) -> CaseSnapshot:
    """A snapshot of cases and road library, cheap enough for the loop (nothing is computed;
    the packed bytes are shared). `mirror`: the worker adds every case mirrored."""
    return CaseSnapshot(
        version=version,
        cases=cases.packed(),
        mirror=mirror,
        spec=library.spec.to_dict(),
        histograms=library.histograms,
        capacity=library.capacity,
    )


def cell_crcs(cells: Sequence[bytes], known: dict[int, tuple[bytes, int]] | None = None) -> list[int]:
    """The CRC-32 of each case's packed cells; `known` (id of a cells object to that object and
    its CRC) spares recomputing the cases seen before, and is updated to these cases."""
    crcs = []
    seen: dict[int, tuple[bytes, int]] = {}
    for cells_of in cells:
        hit = known.get(id(cells_of)) if known is not None else None
        crc = hit[1] if hit is not None and hit[0] is cells_of else zlib.crc32(cells_of)
        seen[id(cells_of)] = (cells_of, crc)
        crcs.append(crc)
    if known is not None:
        known.clear()
        known.update(seen)
    return crcs


def snapshot_fingerprint(snapshot: CaseSnapshot, crcs: Sequence[int]) -> str:
    """A digest of everything a snapshot gives evolution: equal digests, equal chunk results."""
    cases = snapshot.cases
    digest = hashlib.blake2b(digest_size=16)
    digest.update(np.asarray(cases.serials, dtype=np.int64).tobytes())
    digest.update(np.asarray(cases.labels, dtype=np.int64).tobytes())
    digest.update(np.asarray(crcs, dtype=np.uint32).tobytes())
    digest.update(np.asarray([len(c) for c in cases.cells], dtype=np.int64).tobytes())
    digest.update(json.dumps([cases.spec.to_dict(), snapshot.spec, snapshot.capacity, snapshot.mirror],
                             sort_keys=True).encode())
    digest.update(np.ascontiguousarray(snapshot.histograms).tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class CaseDelta:
    """A snapshot as what changed since one the worker holds (`base_fingerprint`): each case
    is a place in the base's cases (`kept`, -1 for a new one) or one of `added`, in order;
    the road models only when they changed."""

    version: int
    base_fingerprint: str
    fingerprint: str  # of the snapshot the delta makes
    kept: tuple[int, ...]
    added: tuple[bytes, ...]
    labels: npt.NDArray[np.int64]
    serials: tuple[int, ...]
    spec: dict[str, Any]
    histograms: npt.NDArray[np.float32] | None  # None: the base's
    capacity: int
    mirror: bool

    def apply(self, base: CaseSnapshot) -> CaseSnapshot:
        """The snapshot this delta makes of `base` (which must be the one it names)."""
        from roverd.core.cases import PackedCases

        new = iter(self.added)
        cells = tuple(next(new) if at < 0 else base.cases.cells[at] for at in self.kept)
        return CaseSnapshot(
            version=self.version,
            cases=PackedCases(cells, self.labels, self.serials, base.cases.spec),
            spec=self.spec,
            histograms=base.histograms if self.histograms is None else self.histograms,
            capacity=self.capacity,
            mirror=self.mirror,
        )


def delta_of(
    snapshot: CaseSnapshot, base: CaseSnapshot, base_fingerprint: str, fingerprint: str
) -> CaseDelta:
    """`snapshot` as a delta on `base` (the cells objects `base` shares with it are named by
    place, the rest sent)."""
    places = {id(cells): i for i, cells in enumerate(base.cases.cells)}
    kept, added = [], []
    for cells in snapshot.cases.cells:
        at = places.get(id(cells), -1)
        if at >= 0 and base.cases.cells[at] is not cells:
            at = -1
        kept.append(at)
        if at < 0:
            added.append(cells)
    same_models = (base.histograms.shape == snapshot.histograms.shape
                   and np.array_equal(base.histograms, snapshot.histograms))
    return CaseDelta(
        version=snapshot.version, base_fingerprint=base_fingerprint, fingerprint=fingerprint,
        kept=tuple(kept), added=tuple(added), labels=snapshot.cases.labels,
        serials=snapshot.cases.serials, spec=snapshot.spec,
        histograms=None if same_models else snapshot.histograms, capacity=snapshot.capacity,
        mirror=snapshot.mirror,
    )


@dataclass(frozen=True)
class ChunkJob:
    """Run `generations` more generations of a lineage from `state` (a new one from `seed`).

    `data` is sent when the cases changed since the worker last saw them (`data_version`):
    the whole snapshot, or a delta on the one the worker holds; `rescore`: the state was
    scored on older cases, so its generation is scored anew first.
    """

    lineage: str
    layout: str
    params: GAParams
    seed: int
    state: EvolutionState | None
    generations: int
    data_version: int
    data: CaseSnapshot | CaseDelta | None
    reference_fitness: float
    provenance: dict[str, Any]
    rescore: bool = False


@dataclass(frozen=True)
class ChunkResult:
    """What one chunk achieved: the lineage's next state, and a Controller when its best beat
    the reference (the controller in use)."""

    lineage: str
    needs_data: bool = False
    state: EvolutionState | None = None
    best_fitness: float = 1.0
    controller: Controller | None = None
    seconds: float = 0.0
    data_fingerprint: str = ""  # of the snapshot the worker now holds (a job's data, or before)
    # with a controller: the region values (C, n) of the cases (mirrors too) under its regions
    # and their spread, what the daemon judges a frame's novelty against (it never builds a
    # case table itself; the spread is computed here, off the daemon's loop)
    familiar: Familiar | None = None

    @property
    def generation(self) -> int:
        """The lineage's generation after this chunk."""
        return self.state.generation if self.state is not None else 0


@dataclass
class _Prepared:
    lineage: str
    data_version: int
    values: CaseValues
    library: RoadLibrary
    cache: ValuesCache  # each case's box values, kept between snapshots


@dataclass
class _Held:
    """The newest snapshot a worker was sent (whole or by delta), what a delta extends."""

    snapshot: CaseSnapshot
    fingerprint: str
    crcs: dict[int, tuple[bytes, int]]  # id of each case's cells: the cells, their CRC-32


class _Cache(threading.local):
    """The newest lineage's prepared cases, per thread: a pool worker has one thread, and
    inline executors in several threads (a Dask worker's) must not share one."""

    prepared: dict[str, _Prepared]
    held: _Held | None

    def __init__(self) -> None:
        self.prepared = {}  # one entry, never the lineage itself
        self.held = None

    def contents(self, snapshot: CaseSnapshot) -> list[int]:
        """Each case's CRC-32 in `snapshot`, the one just received (computed by `_receive`)."""
        held = self.held
        assert held is not None and held.snapshot is snapshot, "_receive keeps what it received"
        return [held.crcs[id(cells)][1] for cells in snapshot.cases.cells]


def _receive(data: CaseSnapshot | CaseDelta) -> CaseSnapshot | None:
    """The snapshot a job's data gives, kept as the one the next delta extends; None when a
    delta extends another snapshot than the one held, or rebuilds another than it names."""
    held = _CACHE.held
    if isinstance(data, CaseDelta):
        if held is None or held.fingerprint != data.base_fingerprint:
            return None
        snapshot = data.apply(held.snapshot)
        known = dict(held.crcs)
    else:
        snapshot, known = data, {}
    crcs = cell_crcs(snapshot.cases.cells, known)
    fingerprint = snapshot_fingerprint(snapshot, crcs)
    if isinstance(data, CaseDelta) and fingerprint != data.fingerprint:
        _CACHE.held = None
        return None
    _CACHE.held = _Held(snapshot, fingerprint, known)
    return snapshot


_CACHE = _Cache()


def run_chunk(job: ChunkJob) -> ChunkResult:
    """Worker entry point: one chunk of generations, from the job's state to the next."""
    from roverd.core.evolve import Evolution
    from roverd.core.regions import RegionLayout

    started = time.perf_counter()
    layout = RegionLayout.parse(job.layout)
    cached = _CACHE.prepared
    prepared = cached.get(job.lineage)
    if job.data is not None:
        snapshot = _receive(job.data)
        if snapshot is None:
            return ChunkResult(job.lineage, needs_data=True)
        cache = prepared.cache if prepared is not None else {}
        values, library = snapshot.values(layout, cache, _CACHE.contents(snapshot))
        prepared = _Prepared(job.lineage, snapshot.version, values, library, cache)
        cached.clear()  # one lineage at a time
        cached[job.lineage] = prepared
    elif prepared is None or prepared.data_version != job.data_version:
        return ChunkResult(job.lineage, needs_data=True)
    if job.state is None:
        evolution = Evolution(layout, job.params, prepared.values, job.seed)
    else:
        evolution = Evolution.resume(layout, job.params, prepared.values, job.state)
        if job.rescore:
            evolution.set_table(prepared.values)
    evolution.run(job.generations)
    _, best = evolution.best
    controller, familiar = None, None
    if best < job.reference_fitness:
        from roverd.core.confidence import Familiar

        controller = evolution.controller(prepared.library, job.provenance)
        inputs = prepared.values.values.inputs(controller.coords[None].astype(np.float64))[0]
        familiar = Familiar.of(controller.coords, inputs)
    return ChunkResult(
        lineage=job.lineage,
        state=evolution.state,
        best_fitness=best,
        controller=controller,
        seconds=time.perf_counter() - started,
        data_fingerprint=_CACHE.held.fingerprint if _CACHE.held is not None else "",
        familiar=familiar,
    )


PART_BYTES = 4_000_000
"""A whole snapshot goes to a pool worker in parts of about this many bytes of cells. Each
part is one pickled message: the pool's queue feeder thread keeps the last message it
pickled until it pickles the next (a whole 28 MB snapshot stayed in the daemon until the
first chunk came back), and the worker holds a message's pickle and what it unpickles at
once."""


def _prefix(snapshot: CaseSnapshot, n: int) -> CaseSnapshot:
    """The snapshot of the first `n` cases of `snapshot`."""
    from roverd.core.cases import PackedCases

    c = snapshot.cases
    return replace(snapshot, cases=PackedCases(c.cells[:n], c.labels[:n], c.serials[:n], c.spec))


def in_parts(
    job: ChunkJob, crcs: dict[int, tuple[bytes, int]], part_bytes: int = PART_BYTES
) -> tuple[list[CaseSnapshot | CaseDelta], ChunkJob]:
    """A job that carries a whole snapshot of more than `part_bytes` of cells as the parts to
    send before it (`hold_part`: a snapshot of its first cases, then deltas that each add
    the next cases) and the job itself with the last delta, which makes the whole snapshot
    again (its fingerprint is the whole one's); any other job as it is, with no parts.
    `crcs`: the sender's cell CRCs by cells object (as `cell_crcs` keeps them; not changed)."""
    snapshot = job.data
    if not isinstance(snapshot, CaseSnapshot):
        return [], job
    cuts, size = [], 0
    for i, cells in enumerate(snapshot.cases.cells[:-1]):
        size += len(cells)
        if size >= part_bytes:
            cuts.append(i + 1)
            size = 0
    if not cuts:
        return [], job
    every = cell_crcs(snapshot.cases.cells, dict(crcs))
    chain = [_prefix(snapshot, n) for n in cuts] + [snapshot]
    prints = [snapshot_fingerprint(part, every[: len(part.cases)]) for part in chain]
    parts: list[CaseSnapshot | CaseDelta] = [chain[0]]
    parts += [delta_of(after, before, base, made)
              for before, after, base, made in zip(chain, chain[1:], prints, prints[1:], strict=False)]
    return parts[:-1], replace(job, data=parts[-1])


def hold_part(data: CaseSnapshot | CaseDelta) -> bool:
    """Worker entry point: keep one part of a snapshot sent in parts (`in_parts`); False when
    a delta did not extend the snapshot held (the job after it then answers `needs_data`)."""
    return _receive(data) is not None


async def send_in_parts(executor: Executor, job: ChunkJob, crcs: dict[int, tuple[bytes, int]]) -> ChunkJob:
    """Send a process pool's worker the parts of a job's whole snapshot (`in_parts`), one
    message at a time; the job to run after them. Other executors (inline: nothing is
    pickled) get the job as it is."""
    if not isinstance(executor, ProcessPoolExecutor):
        return job
    parts, job = in_parts(job, crcs, PART_BYTES)
    loop = asyncio.get_running_loop()
    for part in parts:
        await loop.run_in_executor(executor, hold_part, part)
    return job


def warm_up() -> int:
    """Import the heavy modules once, off the clock (the pool's first job)."""
    import roverd.core.evolve  # noqa: F401

    return 0


class InlineExecutor(Executor):
    """Runs every job in this process when it is submitted: the same chunks, no pool."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        future: Future[T] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:
            future.set_exception(error)
        return future
