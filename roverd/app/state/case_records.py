"""Framed records for a person's teaching data (cases.base and cases.journal): each record
carries its own length and checksum, so one damaged byte costs the record it falls in,
never the file.

A record is a 12-byte head (the magic `RCJ1`, the payload's length, its CRC-32), then the
payload: a 4-byte length, a JSON head, and the blobs the head describes. `scan` reads a
file of them. A record that fails (a bad magic, a length past the end or a checksum that
does not match) is skipped: the scan looks for the next whole record (a magic whose length
fits and whose checksum matches) and goes on from there. So:

- a damaged record before the last whole one is *damage*: it is counted, with what its
  JSON head still says it held when that can be read, and every record after it is kept;
- bytes after the last whole record that are the start of one (fewer than a head, or a
  head whose length points past the end) are a *tail* that a crash cut short;
- anything else after the last whole record (a whole-length record that fails its
  checksum, bytes with no magic) is damage too.

cases.base (version 3 of the case file) is such a file: a head record (format, version,
spec, count, the journal's base token, compactions, the serials excluded), one record per
case (`add`, as the journal's), and the head again as its last record, so a damaged head
costs nothing and the count says exactly how many cases a restore lost.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases

MAGIC = b"RCJ1"
_HEAD = struct.Struct("<4sII")  # magic, payload length, CRC-32 of the payload
_LENGTH = struct.Struct("<I")

BASE_FORMAT = "roverd.cases"
BASE_VERSION = 3

Case = tuple[bytes, int, str, bytes]  # packed cells, command, source, thumbnail


def library_cases(cases: TrainingCases) -> list[tuple[int, Case]]:
    """Every case of a library, oldest first, as a record holds it: its serial, then its
    packed cells, command, source and thumbnail."""
    return [(serial, (cells, int(command), source, thumb))
            for serial, (cells, command), source, thumb
            in zip(cases.serials, cases.encoded(), cases.sources, cases.thumbnails, strict=True)]


def _head_text(head: dict[str, Any]) -> bytes:
    return json.dumps(head, separators=(",", ":")).encode("utf-8")


def record(head: dict[str, Any], blobs: Sequence[bytes] = ()) -> bytes:
    """One record: its framing, the JSON `head` and the `blobs` it describes (the blobs are
    copied once, into the record)."""
    text = _head_text(head)
    parts = [_LENGTH.pack(len(text)), text, *blobs]
    crc = 0
    for part in parts:
        crc = zlib.crc32(part, crc)
    return b"".join([_HEAD.pack(MAGIC, sum(len(part) for part in parts), crc), *parts])


def record_size(head: dict[str, Any], blobs: Sequence[bytes] = ()) -> int:
    """The length of `record(head, blobs)`, without making it."""
    return _HEAD.size + _LENGTH.size + len(_head_text(head)) + sum(len(blob) for blob in blobs)


def _case_head(serial: int, case: Case, extra: dict[str, Any]) -> dict[str, Any]:
    cells, command, source, thumb = case
    return {**extra, "add": [[int(serial), int(command), source, len(cells), len(thumb)]]}


def case_record(serial: int, case: Case, **extra: Any) -> bytes:
    """The record of one case: `add` with its serial, command, source and sizes, then its
    packed cells and thumbnail (`extra`: more head fields, such as the journal's base)."""
    return record(_case_head(serial, case, extra), (case[0], case[3]))


@dataclass(frozen=True)
class Damage:
    """Bytes `start` to `end` that held no whole record, why, and the JSON head found there
    when it could still be read (what the damaged record held)."""

    start: int
    end: int
    reason: str
    head: dict[str, Any] | None = None

    def cases(self) -> int:
        """The cases the damaged record held: its `add` count when its head still reads, else
        one (a record this roverd writes holds at most one case)."""
        if self.head is not None and isinstance(self.head.get("add"), list):
            return len(self.head["add"])
        return 1


@dataclass
class Scan:
    """What a file of records holds: each whole record (its offset, JSON head and blobs), the
    damage between them, and a tail a crash cut short."""

    records: list[tuple[int, dict[str, Any], memoryview]] = field(default_factory=list)
    damaged: list[Damage] = field(default_factory=list)
    tail: Damage | None = None  # the start of a record after the last whole one: a cut-short write
    end: int = 0  # the offset just past the last whole record


def _whole(data: bytes, offset: int) -> tuple[int, memoryview] | None:
    """The end and payload of a whole record at `offset`, or None."""
    end = offset + _HEAD.size
    if end > len(data):
        return None
    magic, size, crc = _HEAD.unpack_from(data, offset)
    if magic != MAGIC or end + size > len(data):
        return None
    payload = memoryview(data)[end : end + size]
    return (end + size, payload) if zlib.crc32(payload) == crc else None


def _next_whole(data: bytes, after: int) -> int:
    """The offset of the next whole record after `after` (len(data) when there is none)."""
    at = data.find(MAGIC, after + 1)
    while at >= 0:
        if _whole(data, at) is not None:
            return at
        at = data.find(MAGIC, at + 1)
    return len(data)


def parse(payload: memoryview) -> tuple[dict[str, Any], memoryview]:
    """The JSON head and the blobs of a record's payload; ValueError when it does not read."""
    if len(payload) < _LENGTH.size:
        raise ValueError("shorter than its head's length")
    (length,) = _LENGTH.unpack_from(payload, 0)
    if _LENGTH.size + length > len(payload):
        raise ValueError(f"its head claims {length} bytes past the record's end")
    try:
        head = json.loads(bytes(payload[_LENGTH.size : _LENGTH.size + length]).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"its head is not JSON ({error})") from None
    if not isinstance(head, dict):
        raise ValueError("its head is not a JSON object")
    return head, payload[_LENGTH.size + length :]


def _what_it_held(data: bytes, start: int, end: int) -> dict[str, Any] | None:
    """The JSON head of the damaged bytes from `start` to `end`, when it still reads (a head
    that no longer says `add` or `drop` is not trusted)."""
    head_end = start + _HEAD.size
    if head_end > end:
        return None
    try:
        head = parse(memoryview(data)[head_end:end])[0]
    except ValueError:
        return None
    return head if ("add" in head or "drop" in head or "format" in head) else None


def _why(data: bytes, start: int) -> str:
    if start + _HEAD.size > len(data):
        return f"a record's head is cut short at byte {start}"
    magic, size, _ = _HEAD.unpack_from(data, start)
    if magic != MAGIC:
        return f"no record at byte {start} (magic {magic!r})"
    if start + _HEAD.size + size > len(data):
        return f"the record at byte {start} claims {size} bytes, past the file's end"
    return f"the record at byte {start} fails its checksum"


def scan(data: bytes) -> Scan:
    """Every whole record of `data`, the damage between them and a cut-short tail (module
    docstring)."""
    found = Scan()
    offset = 0
    while offset < len(data):
        whole = _whole(data, offset)
        if whole is not None:
            end, payload = whole
            try:
                head, blobs = parse(payload)
            except ValueError as error:
                found.damaged.append(Damage(offset, end, f"the record at byte {offset} is unreadable "
                                                         f"({error})"))
            else:
                found.records.append((offset, head, blobs))
            offset = found.end = end
            continue
        reason = _why(data, offset)
        resume = _next_whole(data, offset)
        cut_short = reason.startswith("a record's head is cut short") or "past the file's end" in reason
        damage = Damage(offset, resume, reason, _what_it_held(data, offset, resume))
        if resume == len(data) and cut_short:
            found.tail = damage
        else:
            found.damaged.append(damage)
        offset = resume
    return found


def cases_of(head: dict[str, Any], blobs: memoryview, where: str) -> list[tuple[int, Case]]:
    """The cases a record's `add` lists, each with its serial; ValueError naming the case
    whose sizes do not fit the record."""
    cases, at = [], 0
    for entry in head.get("add", []):
        if not isinstance(entry, list) or len(entry) < 4:
            raise ValueError(f"{where}: an added case is not [serial, command, source, size, ...]")
        serial, command, source, size, *rest = entry
        thumb_size = rest[0] if rest else 0
        if not (isinstance(size, int) and size > 0 and at + size <= len(blobs)):
            raise ValueError(f"{where}: case {serial} claims {size} bytes of cells past the record's end")
        if not (isinstance(thumb_size, int) and thumb_size >= 0 and at + size + thumb_size <= len(blobs)):
            raise ValueError(f"{where}: case {serial} claims {thumb_size} bytes of thumbnail past the "
                             "record's end")
        if not isinstance(serial, int) or not isinstance(command, int):
            raise ValueError(f"{where}: case {serial!r} has no whole-number serial and command")
        cells = bytes(blobs[at : at + size])
        thumb = bytes(blobs[at + size : at + size + thumb_size])
        cases.append((serial, (cells, command, str(source), thumb)))
        at += size + thumb_size
    if at != len(blobs):
        raise ValueError(f"{where}: {len(blobs) - at} bytes of cells no case claims")
    return cases


def base_records(
    cases: Sequence[tuple[int, Case]], spec: dict[str, Any], token: str, compactions: int,
    excluded: Sequence[int],
) -> tuple[int, Callable[[], Iterator[bytes]]]:
    """cases.base, one record at a time: its length, and a call that makes its records in
    order (the head, one record per case, oldest first, the head again), so a compaction
    writes the base without holding a second copy of the library (`encode_base` joins them)."""
    head = record({"format": BASE_FORMAT, "version": BASE_VERSION, "spec": spec, "count": len(cases),
                   "journal_base": token, "compactions": compactions,
                   "excluded": sorted(int(s) for s in excluded)})

    def records() -> Iterator[bytes]:
        yield head
        for serial, case in cases:
            yield case_record(serial, case)
        yield head

    size = 2 * len(head) + sum(record_size(_case_head(serial, case, {}), (case[0], case[3]))
                               for serial, case in cases)
    return size, records


def encode_base(
    cases: Sequence[tuple[int, Case]], spec: dict[str, Any], token: str, compactions: int,
    excluded: Sequence[int],
) -> bytes:
    """cases.base as one bytes object: the head, one record per case (oldest first), the head
    again."""
    return b"".join(base_records(cases, spec, token, compactions, excluded)[1]())


@dataclass
class Base:
    """What cases.base held: its head (None when both copies were damaged), its cases by
    serial, the cases it lost and why."""

    head: dict[str, Any] | None
    cases: dict[int, Case]
    lost: int = 0
    problems: list[str] = field(default_factory=list)


def decode_base(data: bytes, where: str) -> Base:
    """The cases of cases.base, each damaged record costing its case; ValueError when the file
    holds no record of a case base at all."""
    found = scan(data)
    heads = [head for _, head, _ in found.records if head.get("format") == BASE_FORMAT]
    if not heads and not found.records:
        raise ValueError(f"{where}: no readable record of a case base")
    head = heads[0] if heads else None
    if head is not None and head.get("version") != BASE_VERSION:
        raise ValueError(f"{where}: version {head.get('version')!r}, not {BASE_VERSION}")
    base = Base(head, {})
    for offset, record_head, blobs in found.records:
        if "add" not in record_head:
            continue
        try:
            base.cases.update(cases_of(record_head, blobs, f"{where}: the record at byte {offset}"))
        except ValueError as error:
            base.problems.append(str(error))
            base.lost += 1
    for damage in found.damaged:
        base.problems.append(f"{where}: {damage.reason}")
    if found.tail is not None:
        base.problems.append(f"{where}: {found.tail.reason}")
    count = head.get("count") if head is not None else None
    if isinstance(count, int):
        base.lost = max(0, count - len(base.cases))
    else:  # both heads damaged: each damaged record held at most one case
        unread = found.damaged + ([found.tail] if found.tail is not None else [])
        base.lost += sum(d.cases() for d in unread if d.head is None or "add" in d.head)
    return base
