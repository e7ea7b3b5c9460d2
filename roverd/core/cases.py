"""Training cases (frame, command): a bounded library per command, kept as evolution needs them.

A case keeps what evolution needs of its frame and nothing more: the colour histogram of
each 20 px cell of the grid (`HistogramSpec.cell_histograms`), sparse and zlib-compressed,
about 21 kB (43 kB as the dense array roverd stored before) against 530-710 kB for the frame
as PNG. It is exact: the value of any grid box under any
road library is computed from it as from the frame, and a mirrored frame is the same cells
in reversed column order. The tables evolution computes from the cases are in
`roverd.core.case_tables` (re-exported here).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from roverd.core.case_frames import check_frame_size, thumbnail
from roverd.core.case_tables import BOX_CHUNK as BOX_CHUNK
from roverd.core.case_tables import CaseTable as CaseTable
from roverd.core.case_tables import CaseValues as CaseValues
from roverd.core.case_tables import CellArray as CellArray
from roverd.core.case_tables import IntegralCache as IntegralCache
from roverd.core.case_tables import PackedCases as PackedCases
from roverd.core.case_tables import RegionValues as RegionValues
from roverd.core.case_tables import ValuesCache as ValuesCache
from roverd.core.case_tables import mirror_integrals as mirror_integrals
from roverd.core.case_tables import pack_cells as pack_cells
from roverd.core.case_tables import unpack_cells as unpack_cells
from roverd.core.commands import COMMANDS, Command
from roverd.core.replaced import Replaced
from roverd.core.vision import HistogramSpec, ImageArray, RoadLibrary
from roverd.errors import InputError, StateError

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]


CaseSource = Literal["demonstration", "correction", "approval", "asked"]
CASE_SOURCES: tuple[CaseSource, ...] = ("demonstration", "correction", "approval", "asked")


@dataclass(frozen=True, slots=True)
class _Case:
    cells: bytes  # pack_cells of the frame's cell histograms
    command: Command
    serial: int
    source: CaseSource = "demonstration"
    thumbnail: bytes = b""  # a small JPEG of the frame (b"": none, a case stored before them)
    excluded: bool = False  # kept, but not given to evolution
    at: float | None = None  # when it was recorded, on the caller's clock (not saved)


@dataclass(frozen=True, slots=True)
class StoredCase:
    """One stored case as a person reviews it: its serial, label, source, thumbnail and
    whether it is excluded from evolution."""

    serial: int
    command: Command
    source: CaseSource
    thumbnail: bytes
    excluded: bool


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

    A person may exclude a case (`exclude`): it stays in the store, with its place in its
    command's library, but evolution no longer sees it (`packed`, `table`, `counts`,
    `ready`) until it is included again. When a library is over-full its oldest excluded
    case goes first, before the replacement rule picks among the others. `remove` deletes
    cases, `undo_since` the ones recorded since a time and brings back the ones they
    replaced (`Replaced`: for the longest undo), `clear` all of them; each change bumps `version`.
    """

    per_command: int = 15
    min_per_command: int = 10
    replacement: Replacement = "oldest"
    coached_per_command: int = 0
    spec: HistogramSpec = field(default_factory=HistogramSpec)
    _cases: dict[Command, deque[_Case]] = field(init=False, repr=False)
    _coached: dict[Command, deque[_Case]] = field(init=False, repr=False)
    _serial: int = field(init=False, default=0, repr=False)
    _version: int = field(init=False, default=0, repr=False)
    _cache: dict[tuple[int, str], FloatArray] = field(init=False, default_factory=dict, repr=False)
    _replaced: Replaced[_Case] = field(init=False, default_factory=Replaced, repr=False)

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
        self, frame_bgr: ImageArray, command: Command | int, *, source: CaseSource = "demonstration",
        at: float | None = None,
    ) -> bool:
        """Store one case of a 640 x 480 BGR frame, with its thumbnail; False when the library
        did not keep it. `at`: when it was recorded (what `recorded_since` looks at)."""
        return self.add_packed(self.pack(frame_bgr), command, source=source,
                               thumbnail=thumbnail(frame_bgr), at=at)

    def pack(self, frame_bgr: ImageArray) -> bytes:
        """A 640 x 480 BGR frame's packed cell histograms: the costly half of `add`, which
        changes nothing, so it may run in another thread while the library takes cases."""
        return pack_cells(self.spec.cell_histograms(check_frame_size(frame_bgr)))

    def add_packed(
        self, cells: bytes, command: Command | int, *, source: CaseSource = "demonstration",
        thumbnail: bytes = b"", at: float | None = None,
    ) -> bool:
        """Store one case packed by `pack` (an instant), with its `thumbnail` (`thumbnail()` of
        its frame); False when the library did not keep it."""
        return self._append(cells, Command(command), source=source, thumbnail=thumbnail, at=at)

    def _append(
        self, cells: bytes, command: Command, serial: int | None = None,
        source: CaseSource = "demonstration", thumbnail: bytes = b"", excluded: bool = False,
        at: float | None = None,
    ) -> bool:
        if source not in CASE_SOURCES:
            raise InputError(f"source {source!r}: use one of {', '.join(CASE_SOURCES)}")
        self._serial = max(self._serial + 1, serial or 0)
        case = _Case(cells, command, self._serial, source, thumbnail, excluded, at)
        coached = source != "demonstration"
        if coached and self.coached_per_command == 0:
            return False
        self._version += 1
        bucket = (self._coached if coached else self._cases)[command]
        bucket.append(case)
        if len(bucket) > (self.coached_per_command if coached else self.per_command):
            victim = self._victim(bucket)
            gone = bucket[victim]
            del bucket[victim]
            if gone is not case:
                self._replaced.record(at, gone.at, gone)
            return gone is not case
        return True

    # ------------------------------------------------------------------ a person's changes

    @property
    def version(self) -> int:
        """Increases with every change of the store (a case added, removed, excluded)."""
        return self._version

    @property
    def last_serial(self) -> int:
        """The serial the newest case stored was given (0 before any)."""
        return self._serial

    def recorded_since(self, t: float) -> list[int]:
        """The serials of the cases recorded at `t` or later (`at`; restored cases have none)."""
        return [c.serial for c in self._ordered() if c.at is not None and c.at >= t]

    def newest(self, n: int) -> list[int]:
        """The serials of the `n` newest cases."""
        return [c.serial for c in self._ordered()[-n:]] if n > 0 else []

    def remove(self, serials: Collection[int]) -> int:
        """Delete the cases with these serials (an undo); how many there were."""
        wanted = set(serials)
        removed = 0
        for bucket in (*self._cases.values(), *self._coached.values()):
            kept = [c for c in bucket if c.serial not in wanted]
            removed += len(bucket) - len(kept)
            if len(kept) != len(bucket):
                bucket.clear()
                bucket.extend(kept)
        if removed:
            self._version += 1
        return removed

    def undo_since(self, t: float) -> tuple[int, int]:
        """Delete the cases recorded at `t` or later and bring back the ones they replaced;
        (deleted, brought back). A full library ends as it was at `t`."""
        removed = self.remove(self.recorded_since(t))
        back = 0
        for case in self._replaced.take_since(t):
            coached = case.source != "demonstration"
            bucket = (self._coached if coached else self._cases)[case.command]
            if len(bucket) < (self.coached_per_command if coached else self.per_command):
                bucket.append(case)
                ordered = sorted(bucket, key=lambda c: c.serial)
                bucket.clear()
                bucket.extend(ordered)
                back += 1
        if back:
            self._version += 1
        return removed, back

    def clear(self) -> int:
        """Delete every case; how many there were. Serials go on counting (a new case is never
        given an old one's serial by this store)."""
        count = len(self)
        self._replaced.clear()
        for bucket in (*self._cases.values(), *self._coached.values()):
            bucket.clear()
        if count:
            self._version += 1
        return count

    def exclude(self, serials: Collection[int], excluded: bool = True) -> list[int]:
        """Exclude the cases with these serials from evolution (or include them again, with
        `excluded=False`); the serials whose flag changed. InputError naming the serials no
        case has."""
        wanted = set(serials)
        known = {c.serial for c in self._ordered()}
        if unknown := sorted(wanted - known):
            raise InputError(
                f"no stored case has serial {', '.join(map(str, unknown))}; "
                "list the cases to see their serials"
            )
        changed = []
        for bucket in (*self._cases.values(), *self._coached.values()):
            for i, case in enumerate(bucket):
                if case.serial in wanted and case.excluded != excluded:
                    bucket[i] = replace(case, excluded=excluded)  # cases are immutable: copies share them
                    changed.append(case.serial)
        if changed:
            self._version += 1
        return sorted(changed)

    @property
    def excluded_serials(self) -> set[int]:
        """The serials of the excluded cases."""
        return {c.serial for c in self._ordered() if c.excluded}

    def stored(self) -> list[StoredCase]:
        """Every stored case, oldest first, as a person reviews it."""
        return [StoredCase(c.serial, c.command, c.source, c.thumbnail, c.excluded) for c in self._ordered()]

    def copy(self) -> TrainingCases:
        """A copy taken in an instant, to encode or build a table from while this library takes
        new cases (cases are immutable; the table cache is shared)."""
        other = TrainingCases(
            self.per_command, self.min_per_command, self.replacement, self.coached_per_command, self.spec
        )
        other._cases = {c: deque(q) for c, q in self._cases.items()}
        other._coached = {c: deque(q) for c, q in self._coached.items()}
        other._serial = self._serial
        other._version = self._version
        other._cache = self._cache
        return other

    def _victim(self, bucket: deque[_Case]) -> int:
        """Index of the case to drop from an over-full bucket (ordered by time): its oldest
        excluded case, else the one the replacement rule picks."""
        for i, case in enumerate(bucket):
            if case.excluded:
                return i
        if self.replacement == "first":
            return len(bucket) - 1
        if self.replacement == "oldest" or len(bucket) < 3:
            return 0
        serials = [case.serial for case in bucket]
        # the interior case whose removal leaves the smallest gap; the earliest on ties
        gaps = [serials[i + 1] - serials[i - 1] for i in range(1, len(serials) - 1)]
        return 1 + gaps.index(min(gaps))

    def __len__(self) -> int:
        """Every stored case, excluded ones too."""
        return sum(len(q) for q in (*self._cases.values(), *self._coached.values()))

    @property
    def counts(self) -> tuple[int, int, int]:
        """Demonstration cases evolution uses per command: (forward, left, right), each at most
        `per_command` (excluded ones are not counted)."""
        f, left, right = (sum(not case.excluded for case in self._cases[c]) for c in COMMANDS)
        return f, left, right

    @property
    def coached_counts(self) -> tuple[int, int, int]:
        """Coached cases (corrections and approvals) evolution uses per command: (forward,
        left, right)."""
        f, left, right = (sum(not case.excluded for case in self._coached[c]) for c in COMMANDS)
        return f, left, right

    @property
    def corrections(self) -> int:
        """Corrections evolution uses, all commands."""
        return self.coached_of("correction")

    def coached_of(self, source: CaseSource) -> int:
        """Coached cases of `source` (`correction`, `approval`, `asked`) evolution uses."""
        return sum(1 for q in self._coached.values() for case in q
                   if case.source == source and not case.excluded)

    @property
    def ready(self) -> bool:
        """True once every command has at least `min_per_command` cases (evolution may start)."""
        return min(self.counts) >= self.min_per_command

    def _ordered(self) -> list[_Case]:
        every = [case for q in (*self._cases.values(), *self._coached.values()) for case in q]
        return sorted(every, key=lambda c: c.serial)

    def _used(self) -> list[_Case]:
        """The cases evolution sees, oldest first: every case but the excluded ones."""
        return [c for c in self._ordered() if not c.excluded]

    @property
    def labels(self) -> IntArray:
        """Commands of the cases evolution uses, oldest first."""
        return np.array([int(c.command) for c in self._used()], dtype=np.int64)

    def cells(self) -> Iterator[CellArray]:
        """The cell histograms of the cases evolution uses, oldest first."""
        for case in self._used():
            yield unpack_cells(case.cells, self.spec)

    def encoded(self) -> list[tuple[bytes, Command]]:
        """(packed cell histograms, command) of all cases, excluded ones too, oldest first:
        what persistence stores (with `serials`, `sources`, `thumbnails`, `excluded_flags`)."""
        return [(c.cells, c.command) for c in self._ordered()]

    @property
    def thumbnails(self) -> list[bytes]:
        """Each case's thumbnail (oldest first, as `encoded`; b"" for a case without one)."""
        return [c.thumbnail for c in self._ordered()]

    @property
    def excluded_flags(self) -> list[bool]:
        """Whether each case (oldest first, as `encoded`) is excluded from evolution."""
        return [c.excluded for c in self._ordered()]

    @property
    def stored_bytes(self) -> int:
        """Bytes the cases hold in memory (their packed cell histograms)."""
        return sum(len(c.cells) for c in self._ordered())

    @property
    def thumbnail_bytes(self) -> int:
        """Bytes the cases' thumbnails hold in memory."""
        return sum(len(c.thumbnail) for c in self._ordered())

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
        thumbnails: Sequence[bytes] | None = None,
        excluded: Sequence[bool] | None = None,
        *,
        checked: bool = False,
    ) -> TrainingCases:
        """Rebuild a library from `encoded()` output (oldest first), with its `serials`,
        `sources`, `thumbnails` and `excluded` flags if known (`checked`: each case's cells
        were already unpacked under `spec` by the caller, so they are not unpacked again)."""
        for name, values in (("serials", serials), ("sources", sources), ("thumbnails", thumbnails),
                             ("excluded flags", excluded)):
            if values is not None and len(values) != len(cases):
                raise StateError(f"{len(values)} {name} for {len(cases)} training cases")
        if sources is not None and (bad := set(sources) - set(CASE_SOURCES)):
            raise StateError(f"unknown case sources {sorted(bad)}: use {', '.join(CASE_SOURCES)}")
        library = cls(per_command, min_per_command, replacement, coached_per_command,
                      spec if spec is not None else HistogramSpec())
        for i, (packed, command) in enumerate(cases):
            try:
                if not checked:
                    unpack_cells(packed, library.spec)
            except StateError as error:
                raise StateError(f"training case {i}: {error}") from None
            library._append(
                packed,
                Command(command),
                None if serials is None else int(serials[i]),
                "demonstration" if sources is None else sources[i],  # type: ignore[arg-type]
                b"" if thumbnails is None else thumbnails[i],
                False if excluded is None else bool(excluded[i]),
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
        """The cases evolution uses (not the excluded ones) as it needs them, without the
        library's bookkeeping (picklable, cheap: the packed bytes are shared, not copied)."""
        ordered = self._used()
        return PackedCases(
            tuple(c.cells for c in ordered),
            np.array([int(c.command) for c in ordered], dtype=np.int64),
            tuple(c.serial for c in ordered),
            self.spec,
        )
