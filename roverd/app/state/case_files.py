"""Reading a state directory's training cases: cases.base (or an older cases.npz) and its
journal, each damaged record costing its case, and what a person is told of the cases lost."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from roverd.app.state.state_files import (
    CASES_FILE,
    CASES_JOURNAL_FILE,
    CASES_VERSION,
    LEGACY_CASES_FILE,
    read_npz,
    stored_spec,
)
from roverd.core.vision import HistogramSpec
from roverd.errors import RoverError, StateError, StateMismatch

if TYPE_CHECKING:
    from roverd.app.state.case_journal import Replayed
    from roverd.app.state.persistence import Restored, StateStore
    from roverd.core.cases import Replacement, TrainingCases


def restore_warning(lost: int, reasons: Sequence[str], read_only: bool = False) -> str:
    """What a person is told of the training cases a restore could not read back ("" when it
    read them all): how many, and the first reason (one a damaged record or file); `read_only`:
    a reading that moved nothing."""
    if not reasons:
        return ""
    more = f" (and {len(reasons) - 1} more damaged places)" if len(reasons) > 1 else ""
    what = f"{lost} training case{'s' if lost != 1 else ''} could not be read back" if lost else \
        "the training cases' files were damaged"
    if read_only:
        return (f"{what}: {reasons[0]}{more}; the rest are shown, and nothing was moved (a daemon "
                "that starts on these files sets the damaged one aside)")
    return f"{what} at start: {reasons[0]}{more}; the rest were kept, and the damaged file set aside"


def load_journaled_cases(
    store: StateStore,
    per_command: int,
    min_per_command: int,
    replacement: Replacement = "oldest",
    coached_per_command: int = 0,
    spec: HistogramSpec | None = None,
    read_only: bool = False,
) -> tuple[TrainingCases, Replayed]:
    """The stored training cases, with what the files hold (for the saver's next append) and what they
    lost; `read_only` moves nothing and logs nothing (what would be set aside is only counted and
    named in `Replayed.problems`), for a reader beside a running daemon. A damaged record
    costs its cases, counted in `Replayed.lost`; a base that cannot be read at all is set
    aside and the journal's records, which stand alone, are restored without it (and the
    journal set aside after them, so its bytes survive the next save). A journal that does
    not extend the base, or whose tail a crash cut short, is logged and its good records
    kept; one damaged before its end is set aside after them. StateError only for cases
    binned under another [vision] spec."""
    from roverd.app.state.case_journal import replay

    spec = spec if spec is not None else HistogramSpec()
    replayed = _read_base(store, spec, read_only)
    journal = store.path(CASES_JOURNAL_FILE)
    if journal.exists():
        try:
            replay(journal.read_bytes(), replayed, str(journal))
        except (OSError, StateError) as error:
            replayed.appendable, replayed.set_aside = False, True
            replayed.dropped = str(error)
            replayed.problems.append(str(error))
        if read_only:
            pass  # nothing moved, nothing logged: the problems are in `replayed.problems`
        elif replayed.set_aside or not replayed.base_read:
            why = replayed.dropped or "its base could not be read"
            replayed.moved.append(store.quarantine(CASES_JOURNAL_FILE, why,
                            "corrupt" if replayed.set_aside else "set-aside",
                            fix=f"the daemon starts with the case base and the {replayed.records} "
                                "readable journal records; the next save rewrites both"))
        elif replayed.dropped:
            store.log("state_record_dropped", level="warning", file=str(journal),
                     reason=replayed.dropped, records=replayed.records,
                     fix="nothing to do: the next save rewrites the case base and its journal")
    library = _case_library(store, replayed, per_command, min_per_command, replacement,
                                 coached_per_command, spec)
    return library, replayed


def _case_library(store: StateStore, replayed: Replayed, per_command: int, min_per_command: int,
                  replacement: Replacement, coached_per_command: int,
                  spec: HistogramSpec) -> TrainingCases:
    """The library of the replayed cases, each checked on its own: one that does not read
    (cells, command or source) is left out and counted in `replayed.lost`."""
    from roverd.core.cases import CASE_SOURCES, TrainingCases, unpack_cells

    kept = []
    for serial in sorted(replayed.cases):
        cells, command, source, thumb = replayed.cases[serial]
        try:
            unpack_cells(cells, spec)
            if command not in (0, 1, 2) or source not in CASE_SOURCES:
                raise StateError(f"command {command!r} or source {source!r} unknown")
        except StateError as error:
            replayed.lost += 1
            replayed.problems.append(f"training case {serial}: {error}")
            del replayed.cases[serial]
            replayed.appendable = False
            continue
        kept.append((serial, cells, command, source, thumb))
    try:
        return TrainingCases.from_encoded(
            [(cells, command) for _, cells, command, _, _ in kept], per_command, min_per_command,
            replacement, [serial for serial, *_ in kept], [source for *_, source, _ in kept],
            coached_per_command, spec, [thumb for *_, thumb in kept],
            [serial in replayed.excluded for serial, *_ in kept], checked=True,
        )
    except RoverError as error:
        raise StateError(str(error)) from None


def _read_base(store: StateStore, spec: HistogramSpec, read_only: bool = False) -> Replayed:
    """The cases of the case base by serial, with its journal token: cases.base, each damaged
    record costing its case, else an older cases.npz. A base that cannot be read at all is
    set aside (unless `read_only`), and the journal then stands alone; one binned under
    another spec is a StateError."""
    from roverd.app.state.case_journal import Replayed
    from roverd.app.state.case_records import decode_base

    name = CASES_FILE if store.path(CASES_FILE).exists() else LEGACY_CASES_FILE
    path = store.path(name)
    if not path.exists():
        return Replayed({}, "", 0, 0, base_read=False)
    try:
        if name == LEGACY_CASES_FILE:
            replayed = _read_legacy_base(store, spec)
        else:
            data = path.read_bytes()
            try:
                base = decode_base(data, str(path))
            except ValueError as error:
                raise StateError(str(error)) from None
            head = base.head or {}
            if head and stored_spec(head, f"{path}: spec") != spec:
                raise StateMismatch(f"{path}: cases binned with {stored_spec(head, 'spec')}, not the "
                                    f"configured [vision] {spec}")
            token, compactions = head.get("journal_base", ""), head.get("compactions", 0)
            excluded = head.get("excluded", [])
            replayed = Replayed(
                base.cases, token if isinstance(token, str) else "",
                compactions if isinstance(compactions, int) else 0, len(data),
                excluded=({int(s) for s in excluded if isinstance(s, int)} & set(base.cases)
                          if isinstance(excluded, list) else set()),
                lost=base.lost, problems=list(base.problems),
            )
            if base.problems or base.head is None:  # no append may extend a damaged base
                replayed.base = ""
                replayed.base_read = False
    except StateMismatch:
        raise
    except Exception as error:  # a base that does not read must never stop the daemon
        why = str(error) if isinstance(error, RoverError) else f"{type(error).__name__}: {error}"
        count = _legacy_count(store) if name == LEGACY_CASES_FILE else 0
        moved = [] if read_only else [store.quarantine(
            name, why, fix="the daemon starts with the journal's records, which stand alone; delete "
                           "the moved file once inspected")]
        return Replayed({}, "", 0, 0, base_read=False, lost=count, moved=moved,
                        problems=[f"{path}: {why}" + (f" ({count} cases)" if count else "")])
    replayed.legacy = name == LEGACY_CASES_FILE
    return replayed


def _legacy_count(store: StateStore) -> int:
    """The case count an unreadable cases.npz's meta record still gives (0 when it does not)."""
    import json

    try:
        with np.load(store.path(LEGACY_CASES_FILE), allow_pickle=False) as archive:
            count = json.loads(archive["meta"].tobytes().decode("utf-8")).get("count", 0)
    except Exception:  # the meta record is as damaged as the rest
        return 0
    return count if isinstance(count, int) and count >= 0 else 0


def _read_legacy_base(store: StateStore, spec: HistogramSpec) -> Replayed:
    """The cases of cases.npz (versions 1 and 2) by serial, checked, with its journal token."""
    from roverd.app.state.case_journal import Replayed
    from roverd.core.case_frames import decode_frame
    from roverd.core.cases import pack_cells

    path = store.path(LEGACY_CASES_FILE)
    meta, arrays = read_npz(path, "roverd.cases", (1, CASES_VERSION))
    version = meta["version"]
    try:
        blob = arrays["frames" if version == 1 else "cells"]
        offsets, commands = arrays["offsets"], arrays["commands"]
    except KeyError as error:
        raise StateError(f"array {error} missing") from None
    sources: Any = ["demonstration"] * len(commands)
    if version == CASES_VERSION:
        stored = stored_spec(meta, "meta.spec: histogram spec")
        if stored != spec:
            raise StateMismatch(f"meta.spec: cases binned with {stored}, not the configured "
                                f"[vision] {spec}")
        sources = meta.get("sources")
        if not isinstance(sources, list) or len(sources) != len(commands):
            raise StateError("meta.sources: not one source per case")
    if offsets.ndim != 1 or len(offsets) != len(commands) + 1 or offsets[-1] != len(blob):
        raise StateError("frame offsets do not match the frame data")
    if np.any(np.diff(offsets) <= 0) or np.any((commands < 0) | (commands > 2)):
        raise StateError("frame offsets or commands out of range")
    data = blob.tobytes()
    encoded = [
        (data[int(offsets[i]) : int(offsets[i + 1])], int(commands[i])) for i in range(len(commands))
    ]
    if version == 1:
        encoded = [(pack_cells(spec.cell_histograms(decode_frame(png))), c) for png, c in encoded]
    stored_serials = arrays["serials"].tolist() if "serials" in arrays else [0] * len(encoded)
    if len(stored_serials) != len(encoded):
        raise StateError(f"{len(stored_serials)} serials for {len(encoded)} training cases")
    serials, last = [], 0
    for given in stored_serials:  # as the library numbers them: increasing, from 1
        last = max(last + 1, int(given))
        serials.append(last)
    thumbs = _thumbnails(arrays, len(encoded))
    excluded = meta.get("excluded", [])
    if not isinstance(excluded, list) or not all(isinstance(s, int) for s in excluded):
        raise StateError("meta.excluded: not a list of case serials")
    token = meta.get("journal_base", "")
    compactions = meta.get("compactions", 0)
    return Replayed(
        {s: (cells, c, str(source), thumb)
         for s, (cells, c), source, thumb in zip(serials, encoded, sources, thumbs, strict=True)},
        token if isinstance(token, str) else "",
        compactions if isinstance(compactions, int) else 0,
        path.stat().st_size,
        excluded=set(excluded) & set(serials),
    )


def _thumbnails(arrays: dict[str, np.ndarray[Any, Any]], count: int) -> list[bytes]:
    """Each case's thumbnail in cases.npz (b"" for every case of a file written before
    thumbnails)."""
    if "thumbnails" not in arrays:
        return [b""] * count
    blob, offsets = arrays["thumbnails"], arrays.get("thumbnail_offsets")
    if (offsets is None or offsets.ndim != 1 or len(offsets) != count + 1 or offsets[0] != 0
            or offsets[-1] != len(blob) or np.any(np.diff(offsets) < 0)):
        raise StateError("thumbnail_offsets do not match the thumbnails")
    data = blob.tobytes()
    return [data[int(offsets[i]) : int(offsets[i + 1])] for i in range(count)]


def restore_cases(store: StateStore, restored: Restored, per_command: int, min_per_command: int,
                   replacement: Replacement, coached_per_command: int, spec: HistogramSpec) -> None:
    """The training cases into `restored`, with the cases the files lost and why; files
    binned under another spec, or that fail in a way nothing foresaw, are set aside."""
    if not store.has_cases():
        return
    try:
        restored.cases, replayed = load_journaled_cases(
            store, per_command, min_per_command, replacement, coached_per_command, spec)
    except Exception as error:  # a file must never stop the daemon from starting
        mismatch = isinstance(error, StateMismatch)
        reason = str(error) if isinstance(error, RoverError) else f"{type(error).__name__}: {error}"
        for name in (CASES_FILE, LEGACY_CASES_FILE, CASES_JOURNAL_FILE):
            if store.path(name).exists():
                restored.quarantined.append(store.quarantine(
                    name, reason, "set-aside" if mismatch else "corrupt",
                    "the daemon starts without training cases; to use these, set [vision] back "
                    "and move the files back to their names" if mismatch else
                    "the daemon starts without training cases; delete the moved file once inspected"))
        restored.cases_lost_reasons = [reason]
        return
    restored.cases_journal = replayed
    restored.quarantined += replayed.moved
    restored.cases_lost = replayed.lost
    restored.cases_lost_reasons = list(replayed.problems)
