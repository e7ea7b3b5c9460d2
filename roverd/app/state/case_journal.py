"""The case store's saves: cases.base as a base file, and an append-only journal beside it.

A save appends records to `cases.journal` naming the cases dropped since the last save and
carrying the cases added, about 21 kB an approval, instead of rewriting the whole 5-7.5 MB
`cases.base`. The base is rewritten (compacted) only when the journal has grown to three
times the base's size (`JOURNAL_RATIO`, at least `JOURNAL_MIN_BYTES`), or when an append cannot
say what changed (the first save of a process that restored no journal, a save that
failed, a journal whose tail was cut short or that had a damaged record, a base read from
an older `cases.npz`). So the bytes written stay within about 1.33 times the bytes of the
new cases saved (1.5 at twice the base: a third of an hour of coaching's writes went to
rewriting the base), and a restore replays at most about three times the base.

Both files are framed records (roverd.app.state.case_records): each record has its own length
and CRC-32, so a damaged byte costs the record it falls in. A save writes one record for
its drops and changed exclusions (`drop`, `excluded`), then one record per case added
(`add`: `[serial, command, source, cells size, thumbnail size]`, then the packed cells and
the thumbnail), so a damaged byte costs at most one case. The journal's first record, and
every record after it, names the base it extends (`base`, also in the base's head), so a
journal left beside a newer base (a crash between the two writes of a compaction) is
recognised and ignored; the records stand alone, so when the base could not be read they
are restored without it.

At restore the readable records are replayed in order. A tail a crash cut short is dropped
with a log line (the crash lost only that save); a damaged record before it costs its
cases, which are counted, and the journal is set aside after its good records are read
(never overwritten). Either way the next save compacts.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from roverd.app.state.case_records import (
    Case,
    Damage,
    Scan,
    base_records,
    case_record,
    cases_of,
    library_cases,
    record,
    scan,
)
from roverd.app.state.state_files import (
    CASES_FILE,
    CASES_JOURNAL_FILE,
    LEGACY_CASES_FILE,
    Appended,
    Rewritten,
    Streamed,
)
from roverd.errors import StateError

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases
    from roverd.core.vision import HistogramSpec

JOURNAL_FORMAT = "roverd.cases_journal"
JOURNAL_VERSION = 1
JOURNAL_RATIO = 3.0
JOURNAL_MIN_BYTES = 1_000_000
"""The journal may grow to JOURNAL_RATIO times the base's size, and at least to this, before
the base is rewritten."""


def base_token(compactions: int, cells: Iterable[bytes], serials: list[int]) -> str:
    """The name of one base: how many compactions made it, and a hash of its cases (their
    cells in order, hashed one by one: the same as hashing them joined, without the copy)."""
    digest = hashlib.blake2b(digest_size=8)
    for blob in cells:
        digest.update(blob)
    digest.update(struct.pack(f"<{len(serials)}q", *serials))
    return f"{compactions}-{digest.hexdigest()}"


@dataclass
class Replayed:
    """The cases of a base and its journal, by serial, what the files on disk hold, and what
    a restore could not read."""

    cases: dict[int, Case]
    base: str  # the base's token ("" for a base written before journals, or none read)
    compactions: int
    base_bytes: int
    journal_bytes: int = 0
    appendable: bool = False  # the journal extends this base and ends with a whole record
    records: int = 0
    dropped: str = ""  # why the journal's tail (or the whole journal) was not replayed
    set_aside: bool = False  # a record before the end was bad: the journal is set aside
    excluded: set[int] = field(default_factory=set)  # serials kept from evolution
    base_read: bool = True  # False: the base could not be read, the journal stands alone
    legacy: bool = False  # the base is a cases.npz (version 1 or 2): the next save compacts
    lost: int = 0  # cases the files held that could not be read back
    problems: list[str] = field(default_factory=list)  # why, one line a damaged record or file
    moved: list[Path] = field(default_factory=list)  # the files restore set aside


def _extends(found: Scan) -> str | None:
    """The base token the journal names (its head's, or a record's), None when no readable
    record names one."""
    for _, head, _ in found.records:
        if "base" in head:
            return str(head["base"])
    return None


def replay(data: bytes, into: Replayed, what: str = CASES_JOURNAL_FILE) -> Replayed:
    """Apply a journal's readable records to the cases of its base, in order (see the module
    and roverd.app.state.case_records): a damaged record costs its cases, counted in `into.lost`,
    and sets the journal aside; a tail a crash cut short is dropped. Only the cells of the
    cases added are copied out of `data`."""
    found = scan(data)
    heads = [head for _, head, _ in found.records if head.get("format") == JOURNAL_FORMAT]
    if heads and heads[0].get("version") != JOURNAL_VERSION:
        raise StateError(f"{what}: not a version {JOURNAL_VERSION} {JOURNAL_FORMAT} file")
    extends = _extends(found)
    if into.base_read and (not into.base or (extends is not None and extends != into.base)):
        into.dropped = (f"{what}: extends base {extends!r}, not the case base's {into.base!r} "
                        "(a compaction ended before its journal was written)")
        return into
    events: list[tuple[int, Damage | tuple[dict[str, Any], memoryview]]] = [
        (offset, (head, blobs)) for offset, head, blobs in found.records]
    events += [(damage.start, damage) for damage in found.damaged]
    if found.tail is not None:  # what a crash cut short is lost too, though nothing is set aside
        events.append((found.tail.start, found.tail))
    # The cases of damaged records: by serial where the head still reads, else counted (a
    # record holds at most one case). A later drop of one of them means it was not lost: by
    # serial, or, for a serial no readable record holds, one of the uncounted.
    # The cases an unreadable base lost count the same way.
    lost_serials: set[int] = set()
    unknown, seen = (0, set(into.cases)) if into.base_read else (into.lost, set(into.cases))
    into.lost -= unknown
    for offset, event in sorted(events, key=lambda item: item[0]):
        if isinstance(event, Damage):
            if event.head is None:
                unknown += event.cases()
            else:  # its head still says which cases it held, if any
                added = event.head.get("add")
                lost_serials |= {int(entry[0]) for entry in (added if isinstance(added, list) else [])
                                 if isinstance(entry, list) and entry and isinstance(entry[0], int)}
            into.problems.append(f"{what}: {event.reason}")
            into.set_aside = into.set_aside or event is not found.tail
            continue
        record_head, blobs = event
        if record_head.get("format") == JOURNAL_FORMAT:
            continue
        try:
            _apply(record_head, blobs, into, f"{what}: the record at byte {offset}")
        except (ValueError, TypeError) as error:  # whole, yet it does not say what it holds
            added = record_head.get("add")
            unknown += len(added) if isinstance(added, list) else 1
            into.problems.append(str(error))
            into.set_aside = True
            continue
        for serial in (int(serial) for serial in record_head.get("drop", [])):
            if serial in lost_serials:
                lost_serials.discard(serial)
            elif serial not in seen and unknown:
                unknown -= 1
        seen |= set(into.cases)
        into.records += 1
    into.lost += len(lost_serials - set(into.cases)) + unknown
    if found.tail is not None:
        into.dropped = f"{what}: the last record is cut short ({found.tail.reason})"
    if into.set_aside:
        into.dropped = "; ".join(into.problems)
    into.journal_bytes = found.end if not found.damaged else len(data)
    into.appendable = (not into.dropped and bool(heads) and into.base_read and not into.legacy)
    return into


def _apply(head: dict[str, Any], blobs: memoryview, into: Replayed, where: str) -> None:
    """One record's drops, adds and exclusions; ValueError (nothing applied) when it does not
    say what it holds."""
    added = cases_of(head, blobs, where)
    dropped = [int(serial) for serial in head.get("drop", [])]
    excluded = {int(serial) for serial in head["excluded"]} if "excluded" in head else None
    for serial in dropped:
        into.cases.pop(serial, None)
    into.cases.update(added)
    if excluded is not None:
        into.excluded = excluded


# --------------------------------------------------------------------------- the saver's side


@dataclass
class _Written:
    """What a save put on disk: the serials of the cases in base and journal, the library
    they are of, the base's token, compaction count and size, and the journal's size. The
    base fields are filled by the encode in its thread (a compaction), read only after it
    succeeded."""

    cases: set[int]
    library: TrainingCases
    base: str = ""
    compactions: int = 0
    base_bytes: int = 0
    journal_bytes: int = 0
    excluded: set[int] = field(default_factory=set)


@dataclass
class CaseJournal:
    """On the loop: what the next save of the case store writes, an append or a compaction.

    Cases are immutable and a library never gives two the same serial, so the difference
    to the library now is found by serials alone, without the library's help and without
    keeping a dropped case's cells alive until the next save. Another library object (one
    put in the daemon's state in place of the restored one) is written in full.
    """

    min_bytes: int = JOURNAL_MIN_BYTES
    ratio: float = JOURNAL_RATIO
    _on_disk: _Written | None = field(default=None, repr=False)  # None: unknown, compact
    _prepared: tuple[int, _Written] | None = field(default=None, repr=False)
    compactions_written: int = 0
    appends_written: int = 0
    _counted: int = field(default=0, repr=False)  # compactions made so far (restored ones too)

    def restored(self, replayed: Replayed | None, cases: TrainingCases | None) -> None:
        """The files as restore found them, and the library built from them: the first save
        appends when the journal can be extended, else compacts."""
        if replayed is None or cases is None or not replayed.appendable:
            self._on_disk = None
            if replayed is not None:
                self._counted = replayed.compactions
            return
        self._on_disk = _Written(set(replayed.cases), cases, replayed.base, replayed.compactions,
                                 replayed.base_bytes, replayed.journal_bytes,
                                 replayed.excluded & set(replayed.cases))

    def update(
        self, cases: TrainingCases, written: int | None, version: int
    ) -> Callable[[], bytes | Appended | Rewritten]:
        """What a save of `version` writes, given the version the last successful save wrote
        (`written`; None: none since start). The copy is taken now, on the loop; the returned
        call encodes it (off the loop)."""
        if self._prepared is None:
            base = self._on_disk if written is None else None
        else:
            base = self._prepared[1] if self._prepared[0] == written else None  # else it failed
        items = library_cases(cases)  # the copy taken on the loop
        now = {serial for serial, _ in items}
        excluded = cases.excluded_serials
        if base is not None and base.library is cases:
            dropped = sorted(base.cases - now)
            cases_added = [item for item in items if item[0] not in base.cases]
            new_bytes = sum(len(cells) + len(thumb) for _, (cells, _c, _s, thumb) in cases_added)
            limit = max(self.min_bytes, int(self.ratio * base.base_bytes))
            if base.base and base.journal_bytes + new_bytes <= limit:
                after = _Written(now, cases, base.base, base.compactions, base.base_bytes, 0, excluded)
                self._prepared = (version, after)
                head: dict[str, Any] = {"base": base.base, "drop": dropped}
                if excluded != base.excluded & now:
                    head["excluded"] = sorted(excluded)
                token = base.base

                def append() -> Appended:
                    # one record for the drops, one for each case: a damaged byte costs one case
                    data = record(head) if (dropped or "excluded" in head) else b""
                    data += b"".join(case_record(serial, case, base=token) for serial, case in cases_added)
                    after.journal_bytes = base.journal_bytes + len(data)
                    self.appends_written += 1
                    return Appended(data, CASES_JOURNAL_FILE)

                return append
        compactions = (base.compactions if base is not None else self._counted) + 1
        self._counted = compactions
        after = _Written(now, cases, "", compactions, excluded=excluded)
        self._prepared = (version, after)
        spec = cases.spec

        def compact() -> Rewritten:
            return self._compact(after, items, spec)

        return compact

    def _compact(self, after: _Written, items: list[tuple[int, Case]], spec: HistogramSpec) -> Rewritten:
        token = base_token(after.compactions, (case[0] for _, case in items), [serial for serial, _ in items])
        # made record by record as it is written: the library is not copied whole (27 MB more
        # at the roverd profile's full store, three copies before)
        size, records = base_records(items, spec.to_dict(), token, after.compactions, sorted(after.excluded))
        header = record({"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, "base": token})
        after.base, after.base_bytes, after.journal_bytes = token, size, len(header)
        self.compactions_written += 1
        return Rewritten(((CASES_FILE, Streamed(records, size)), (CASES_JOURNAL_FILE, header)),
                         removed=(LEGACY_CASES_FILE,))
