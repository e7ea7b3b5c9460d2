"""The case store's saves: cases.npz as a base file, and an append-only journal beside it.

A save appends one record to `cases.journal` naming the cases dropped since the last save
and carrying the cases added, about 40 kB an approval, instead of rewriting the whole
5-7.5 MB `cases.npz`. The base is rewritten (compacted) only when the journal has grown to
twice the base's size (`JOURNAL_RATIO`, at least `JOURNAL_MIN_BYTES`), or when an append
cannot say what changed (the first save of a process that restored no journal, a save that
failed, a journal whose tail was cut short). So the bytes written stay within about 1.5
times the bytes of the new cases saved, and a restore replays at most about twice the base.

The journal is binary, one record after another: a 12-byte head (the magic `RCJ1`, the
payload's length, its CRC-32), then the payload: a 4-byte length, a JSON record, and the
packed cells of the cases it adds, each followed by its thumbnail. The JSON record's `add`
lists `[serial, command, source, cells size, thumbnail size]` (a record written before
thumbnails has no fifth field), and `excluded`, when the cases excluded from evolution
changed, the serials excluded after it. Its first record names the base it extends (`base`, also
in cases.npz's meta record), so a journal left beside a newer base (a crash between the
two writes of a compaction) is recognised and ignored. At restore the records are replayed
in order; a record cut short by a crash, or failing its checksum, ends the replay there:
the last one is dropped with a log line (the crash it stands for lost only that save), an
earlier one sets the journal aside. Either way the next save compacts.
"""

from __future__ import annotations

import hashlib
import json
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from roverd.app.state_files import (
    CASES_FILE,
    CASES_JOURNAL_FILE,
    Appended,
    Rewritten,
    encode_cases,
)
from roverd.errors import StateError

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases
    from roverd.core.vision import HistogramSpec

JOURNAL_FORMAT = "roverd.cases_journal"
JOURNAL_VERSION = 1
JOURNAL_MAGIC = b"RCJ1"
JOURNAL_RATIO = 2.0
JOURNAL_MIN_BYTES = 1_000_000
"""The journal may grow to JOURNAL_RATIO times the base's size, and at least to this, before
the base is rewritten."""
_HEAD = struct.Struct("<4sII")  # magic, payload length, CRC-32 of the payload
_LENGTH = struct.Struct("<I")

Case = tuple[bytes, int, str, bytes]  # packed cells, command, source, thumbnail


def record(head: dict[str, Any], blobs: Sequence[bytes] = ()) -> bytes:
    """One journal record: its framing, the JSON `head` and the `blobs` it describes."""
    text = json.dumps(head, separators=(",", ":")).encode("utf-8")
    payload = _LENGTH.pack(len(text)) + text + b"".join(blobs)
    return _HEAD.pack(JOURNAL_MAGIC, len(payload), zlib.crc32(payload)) + payload


def base_token(compactions: int, blob: bytes, serials: list[int]) -> str:
    """The name of one base: how many compactions made it, and a hash of its cases."""
    digest = hashlib.blake2b(blob, digest_size=8)
    digest.update(struct.pack(f"<{len(serials)}q", *serials))
    return f"{compactions}-{digest.hexdigest()}"


@dataclass
class Replayed:
    """The cases of a base and its journal, by serial, and what the files on disk hold."""

    cases: dict[int, Case]
    base: str  # the base's token ("" for a base written before journals)
    compactions: int
    base_bytes: int
    journal_bytes: int = 0
    appendable: bool = False  # the journal extends this base and ends with a whole record
    records: int = 0
    dropped: str = ""  # why the journal's tail (or the whole journal) was not replayed
    set_aside: bool = False  # a record before the end was bad: the journal is set aside
    excluded: set[int] = field(default_factory=set)  # serials kept from evolution


def replay(data: bytes, into: Replayed, what: str = CASES_JOURNAL_FILE) -> Replayed:
    """Apply a journal's records to the cases of its base, in order (see the module). Only
    the cells of the cases added are copied out of `data`."""
    offset, first = 0, True
    view = memoryview(data)
    while offset < len(data):
        end = offset + _HEAD.size
        if end > len(data):
            into.dropped = f"{what}: the last record's head is cut short at byte {offset}"
            break
        magic, size, crc = _HEAD.unpack_from(data, offset)
        payload = view[end : end + size]
        if magic != JOURNAL_MAGIC:
            into.dropped = f"{what}: no record at byte {offset} (magic {magic!r})"
            into.set_aside = True
            break
        if len(payload) < size:
            into.dropped = (f"{what}: the last record (byte {offset}) is cut short: "
                            f"{len(payload)} of {size} bytes")
            break
        if zlib.crc32(payload) != crc:
            into.dropped = f"{what}: the record at byte {offset} fails its checksum"
            into.set_aside = end + size < len(data)
            break
        try:
            head, blobs = _parse(payload)
        except (ValueError, KeyError, TypeError, struct.error) as error:
            raise StateError(f"{what}: the record at byte {offset} is unreadable ({error})") from None
        if first:
            if head.get("format") != JOURNAL_FORMAT or head.get("version") != JOURNAL_VERSION:
                raise StateError(f"{what}: not a version {JOURNAL_VERSION} {JOURNAL_FORMAT} file")
            if head.get("base") != into.base or not into.base:
                into.dropped = (f"{what}: extends base {head.get('base')!r}, not cases.npz's "
                                f"{into.base!r} (a compaction ended before its journal was written)")
                return into
            first = False
        else:
            _apply(head, blobs, into, f"{what}: the record at byte {offset}")
            into.records += 1
        offset = end + size
    into.journal_bytes = offset
    into.appendable = not into.dropped and not first
    return into


def _parse(payload: memoryview) -> tuple[dict[str, Any], memoryview]:
    (length,) = _LENGTH.unpack_from(payload, 0)
    head = json.loads(bytes(payload[_LENGTH.size : _LENGTH.size + length]).decode("utf-8"))
    if not isinstance(head, dict):
        raise TypeError("its head is not a JSON object")
    return head, payload[_LENGTH.size + length :]


def _apply(head: dict[str, Any], blob: memoryview, into: Replayed, where: str) -> None:
    cases = into.cases
    for serial in head.get("drop", []):
        cases.pop(int(serial), None)
    at = 0
    for entry in head.get("add", []):
        serial, command, source, size, *rest = entry
        thumb_size = rest[0] if rest else 0
        if not (isinstance(size, int) and size > 0 and at + size <= len(blob)):
            raise StateError(f"{where}: case {serial} claims {size} bytes of cells past the record's end")
        if not (isinstance(thumb_size, int) and thumb_size >= 0 and at + size + thumb_size <= len(blob)):
            raise StateError(f"{where}: case {serial} claims {thumb_size} bytes of thumbnail past the "
                             "record's end")
        cells = bytes(blob[at : at + size])
        thumb = bytes(blob[at + size : at + size + thumb_size])
        cases[int(serial)] = (cells, int(command), str(source), thumb)
        at += size + thumb_size
    if at != len(blob):
        raise StateError(f"{where}: {len(blob) - at} bytes of cells no case claims")
    if "excluded" in head:
        into.excluded = {int(serial) for serial in head["excluded"]}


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
        serials, sources, thumbs = cases.serials, cases.sources, cases.thumbnails
        encoded = cases.encoded()
        now = set(serials)
        excluded = cases.excluded_serials
        if base is not None and base.library is cases:
            dropped = sorted(base.cases - now)
            added = [i for i, s in enumerate(serials) if s not in base.cases]
            new_bytes = sum(len(encoded[i][0]) + len(thumbs[i]) for i in added)
            limit = max(self.min_bytes, int(self.ratio * base.base_bytes))
            if base.base and base.journal_bytes + new_bytes <= limit:
                after = _Written(now, cases, base.base, base.compactions, base.base_bytes, 0, excluded)
                self._prepared = (version, after)
                head: dict[str, Any] = {
                    "drop": dropped,
                    "add": [[serials[i], int(encoded[i][1]), sources[i], len(encoded[i][0]),
                             len(thumbs[i])] for i in added],
                }
                if excluded != base.excluded & now:
                    head["excluded"] = sorted(excluded)
                blobs = [part for i in added for part in (encoded[i][0], thumbs[i])]

                def append() -> Appended:
                    data = record(head, blobs) if (dropped or added or "excluded" in head) else b""
                    after.journal_bytes = base.journal_bytes + len(data)
                    self.appends_written += 1
                    return Appended(data, CASES_JOURNAL_FILE)

                return append
        compactions = (base.compactions if base is not None else self._counted) + 1
        self._counted = compactions
        after = _Written(now, cases, "", compactions, excluded=excluded)
        self._prepared = (version, after)
        items = [(cells, int(command)) for cells, command in encoded]
        spec = cases.spec

        def compact() -> Rewritten:
            return self._compact(after, items, serials, sources, spec, thumbs)

        return compact

    def _compact(self, after: _Written, items: list[tuple[bytes, int]], serials: list[int],
                 sources: Sequence[str], spec: HistogramSpec, thumbs: Sequence[bytes]) -> Rewritten:
        blob = b"".join(cells for cells, _ in items)
        token = base_token(after.compactions, blob, serials)
        data = encode_cases(items, serials, sources, spec, {"journal_base": token,
                                                           "compactions": after.compactions},
                            thumbnails=thumbs, excluded=sorted(after.excluded))
        header = record({"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, "base": token})
        after.base, after.base_bytes, after.journal_bytes = token, len(data), len(header)
        self.compactions_written += 1
        return Rewritten(((CASES_FILE, data), (CASES_JOURNAL_FILE, header)))
