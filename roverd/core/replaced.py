"""What a full library replaced lately, kept for as long as an undo reaches back, so an undo brings it back.

A bounded library (the case store, the road library) makes room for a new entry by dropping
an old one. An undo of the last seconds removes the new entries; without this memory the
old ones they replaced would be gone too, and a full library would end the undo emptier
than it was before (25 of 25 cases, some replaced, an undo, 23). Pure: times are the
caller's clock, as the entries' own times are.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Generic, TypeVar

KEPT_S = 60.0
"""How long a replaced entry is remembered, in seconds of the caller's clock: the longest
undo a page may ask for (roverd.core.remote.MAX_UNDO_S is this)."""

T = TypeVar("T")


@dataclass
class Replaced(Generic[T]):
    """The entries a library replaced in the newest `kept_s`, oldest replacement first: each
    with when it was replaced and when it was itself recorded (None: before this run)."""

    kept_s: float = KEPT_S
    _entries: deque[tuple[float, float | None, T]] = field(default_factory=deque, repr=False)

    def record(self, at: float | None, entry_at: float | None, entry: T) -> None:
        """`entry` (recorded at `entry_at`) made room for a new entry recorded at `at`; a new
        entry without a time (restored from disk) is never undone, so nothing is kept."""
        if at is None:
            return
        self._entries.append((at, entry_at, entry))
        while self._entries and self._entries[0][0] < at - self.kept_s:
            self._entries.popleft()

    def take_since(self, t: float) -> list[T]:
        """What an undo of everything recorded at `t` or later brings back, oldest replacement
        first: the entries replaced since `t` that were themselves recorded before it (one
        recorded since `t` is undone with the rest). Forgotten here either way."""
        back: list[T] = []
        while self._entries and self._entries[-1][0] >= t:
            _at, entry_at, entry = self._entries.pop()
            if entry_at is None or entry_at < t:
                back.append(entry)
        back.reverse()
        return back

    def clear(self) -> None:
        """Forget everything (the library was cleared: nothing it held comes back)."""
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)
