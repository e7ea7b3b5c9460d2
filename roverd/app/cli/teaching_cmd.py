"""`roverd cases list|undo|exclude|include|clear`, `road clear`, `lineage reset`: the teaching data.

Each command that changes something takes the state directory's lock (roverd/app/state/persistence.py
`StateLock`), which a running daemon holds from start to exit: while one runs, the command
refuses and says so (the phone page makes the same changes through the daemon), so it can
never write beside the daemon's own saves. `cases list` only reads: it takes no lock and moves
no file, so it runs beside a daemon and shows the cases as of its last save.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from roverd.app.cli.arguments import config_choice, whole_number
from roverd.app.config import RoverConfig, load_config
from roverd.app.logs import EventLog
from roverd.app.state import teaching_data
from roverd.app.state.case_files import load_journaled_cases, restore_warning
from roverd.app.state.persistence import (
    CASES_FILE,
    CASES_JOURNAL_FILE,
    CONTROLLER_FILE,
    LEGACY_CASES_FILE,
    LIBRARY_FILE,
    LINEAGE_FILE,
    SetAside,
    StateStore,
    encode_library,
)
from roverd.app.state.state_io import StateLock
from roverd.errors import StateError

if TYPE_CHECKING:
    from collections.abc import Iterator

    from roverd.app.state.case_journal import Replayed
    from roverd.core.cases import StoredCase, TrainingCases

BUSY_FIX = (
    "make the change on its phone page (Undo, Review), or stop it first (`sudo systemctl stop "
    "roverd`, or Ctrl-C in its terminal) and run this again"
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `cases`, `road` and `lineage`."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", default=None, help="configuration file, as given to run")
    common.add_argument("--state-dir", default=None, help="state directory, as given to run")

    cases = sub.add_parser(
        "cases", help="review and change the stored training cases (no daemon running)",
        description="The training cases of a state directory: list them, remove the newest, "
        "exclude some from evolution (they stay stored) or include them again, or remove all. "
        "Refused while roverd runs with the state directory: the phone page does the same.",
    )
    actions = cases.add_subparsers(dest="action", required=True, metavar="ACTION")
    listing = actions.add_parser("list", parents=[common], help="one line per case, oldest first")
    listing.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    listing.add_argument("--thumbnails", metavar="DIR", default=None,
                         help="also write each case's thumbnail to DIR/<serial>-<command>.jpg")
    listing.set_defaults(func=run_cases_list)
    undo = actions.add_parser("undo", parents=[common], help="remove the N cases stored last")
    undo.add_argument("n", type=whole_number(1, "N"), metavar="N", help="how many of the newest cases")
    undo.set_defaults(func=run_cases_undo)
    for name, excluded in (("exclude", True), ("include", False)):
        action = actions.add_parser(
            name, parents=[common],
            help=("keep cases from evolution (they stay stored)" if excluded
                  else "give excluded cases back to evolution"),
        )
        action.add_argument("serials", nargs="+", type=whole_number(1, "serial"), metavar="SERIAL",
                            help="the cases' serials, as `roverd cases list` shows them")
        action.set_defaults(func=run_cases_exclude, excluded=excluded)
    clear = actions.add_parser("clear", parents=[common], help="remove every case (needs --yes)")
    clear.add_argument("--yes", action="store_true", help="yes, remove every case")
    clear.set_defaults(func=run_cases_clear)

    road = sub.add_parser("road", help="the road library (no daemon running)",
                          description="Clear the road library of a state directory; refused while "
                          "roverd runs with it.")
    road_actions = road.add_subparsers(dest="action", required=True, metavar="ACTION")
    road_clear = road_actions.add_parser("clear", parents=[common],
                                         help="remove every road sample (needs --yes)")
    road_clear.add_argument("--yes", action="store_true", help="yes, remove every road sample")
    road_clear.set_defaults(func=run_road_clear)

    lineage = sub.add_parser("lineage", help="the evolution lineage (no daemon running)",
                             description="Start a fresh lineage: lineage.npz and controller.json "
                             "are set aside (renamed, never deleted); the daemon's next evolution "
                             "start is a new lineage with the next number and seed. Refused while "
                             "roverd runs with the state directory.")
    lineage_actions = lineage.add_subparsers(dest="action", required=True, metavar="ACTION")
    reset = lineage_actions.add_parser("reset", parents=[common], help="start a fresh lineage")
    reset.set_defaults(func=run_lineage_reset)


READ_ATTEMPTS = 3
"""Reads of the case files a read-only list tries before giving up on a daemon saving between."""


class _Held:
    """The config, the state directory (locked while the command runs, unless `read_only`: then
    nothing is taken nor moved, and `running` is the pid of a daemon on it) and its store."""

    def __init__(self, args: argparse.Namespace, read_only: bool = False) -> None:
        from roverd.app.cli.run_cmd import state_dir_of

        self.config: RoverConfig = load_config(config_choice(args.config))
        self.state_dir: Path = state_dir_of(args.state_dir, self.config)
        self.lock = StateLock(self.state_dir)
        self.store = StateStore(self.state_dir, EventLog(sys.stderr))
        self.read_only = read_only
        self.running: int | None = None

    def __enter__(self) -> _Held:
        if not self.state_dir.is_dir():
            raise StateError(f"{self.state_dir}: no such state directory; give the --state-dir "
                             "(and --config) roverd runs with")
        if self.read_only:
            self.running = self.lock.holder()
        else:
            self.lock.acquire(BUSY_FIX)
        return self

    def __exit__(self, *exc: object) -> None:
        self.lock.release()
        self.store.log.flush(2.0)

    def _stamps(self) -> list[tuple[int, int, int] | None]:
        """Each case file's inode, mtime and size (None: absent): a save changes one of them."""
        stamps: list[tuple[int, int, int] | None] = []
        for name in (CASES_FILE, LEGACY_CASES_FILE, CASES_JOURNAL_FILE):
            try:
                found = self.store.path(name).stat()
            except OSError:
                stamps.append(None)
                continue
            stamps.append((found.st_ino, found.st_mtime_ns, found.st_size))
        return stamps

    def _load(self) -> tuple[TrainingCases, Replayed]:
        """The case files read once (read-only: again while a daemon's save changed them between)."""
        c = self.config
        for _ in range(READ_ATTEMPTS if self.read_only else 1):
            before = self._stamps()
            loaded = load_journaled_cases(
                self.store, c.cases.per_command, c.cases.min_per_command, c.cases.replacement,
                c.cases.coached_per_command, c.vision.spec(), read_only=self.read_only)
            if not self.read_only or self._stamps() == before:
                return loaded
        raise StateError(f"{self.state_dir}: the case files changed during each of {READ_ATTEMPTS} "
                         "reads (roverd is saving); run this again")

    def cases(self) -> TrainingCases:
        """The stored cases (an empty store when there are no case files)."""
        c = self.config
        if not self.store.has_cases():
            return c.cases.store(c.vision.spec())
        try:
            cases, replayed = self._load()
        except StateError as error:
            raise StateError(f"{self.store.path(CASES_FILE)}: {error}; `roverd run` would set it aside "
                             "at start (it starts without it)") from None
        self._replayed = replayed
        warning = restore_warning(replayed.lost, replayed.problems, self.read_only)
        if warning:
            _say(warning)
        return cases

    def save_cases(self, cases: TrainingCases) -> None:
        """Write the changed cases as the daemon does: an append to the journal, or a new base."""
        from roverd.app.state.case_journal import CaseJournal

        journal = CaseJournal()
        journal.restored(getattr(self, "_replayed", None), cases)
        self.store.write(CASES_FILE, journal.update(cases, None, 1)())


def _say(text: str) -> None:
    print(text, file=sys.stderr)


def run_cases_list(args: argparse.Namespace) -> int:
    """Print every stored case: serial, command, source, whether excluded, thumbnail size, as
    they were saved last (read-only: beside a running daemon too)."""
    with _Held(args, read_only=True) as held:
        cases = held.cases()
        stored = cases.stored()
        folder = Path(args.thumbnails).expanduser() if args.thumbnails else None
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        for line in _lines(stored, args.json):
            print(line)
        if folder is not None:
            written = 0
            for case in stored:
                if case.thumbnail:
                    (folder / f"{case.serial}-{case.command.letter}.jpg").write_bytes(case.thumbnail)
                    written += 1
            _say(f"{written} thumbnails written to {folder}")
        f, left, right = cases.counts
        _say(f"{len(stored)} cases in {held.state_dir} as of its last save "
             f"({len(cases.excluded_serials)} excluded); evolution uses F {f}, L {left}, R {right} "
             f"demonstrations and {sum(cases.coached_counts)} coached")
        if held.running is not None:
            _say(f"roverd{f' (pid {held.running})' if held.running else ''} is running with "
                 f"{held.state_dir}: cases taught since its last save are not shown yet (its page "
                 "shows them now)")
    return 0


def _lines(stored: list[StoredCase], as_json: bool) -> Iterator[str]:
    if not as_json:
        yield f"{'serial':>6}  cmd  {'source':<13}  {'excluded':<8}  thumbnail"
    for case in stored:
        if as_json:
            yield json.dumps({"serial": case.serial, "command": case.command.letter,
                              "source": case.source, "excluded": case.excluded,
                              "thumbnail_bytes": len(case.thumbnail)})
        else:
            thumb = f"{len(case.thumbnail)} B" if case.thumbnail else "none"
            yield (f"{case.serial:>6}  {case.command.letter:<3}  {case.source:<13}  "
                   f"{'yes' if case.excluded else 'no':<8}  {thumb}")


def _edit_cases(args: argparse.Namespace, edit: str) -> int:
    with _Held(args) as held:
        cases = held.cases()
        if edit == "undo":
            outcome = teaching_data.undo_newest(cases, args.n)
        elif edit == "clear":
            outcome = teaching_data.clear_cases(cases)
        else:
            outcome = teaching_data.exclude(cases, tuple(args.serials), args.excluded)
        if outcome.cases_changed:
            held.save_cases(cases)
        _say(f"{held.state_dir}: {outcome.text}")
    return 0


def run_cases_undo(args: argparse.Namespace) -> int:
    """Remove the N newest cases."""
    return _edit_cases(args, "undo")


def run_cases_exclude(args: argparse.Namespace) -> int:
    """Exclude cases from evolution, or include them again."""
    return _edit_cases(args, "exclude")


def run_cases_clear(args: argparse.Namespace) -> int:
    """Remove every case (only with --yes)."""
    if not args.yes:
        raise StateError("cases clear removes every training case for good; add --yes to do it "
                         "(or exclude some: `roverd cases exclude SERIAL`)")
    return _edit_cases(args, "clear")


def run_road_clear(args: argparse.Namespace) -> int:
    """Remove every road sample (only with --yes)."""
    if not args.yes:
        raise StateError("road clear removes every road sample for good; add --yes to do it")
    with _Held(args) as held:
        path = held.store.path(LIBRARY_FILE)
        if not path.exists():
            _say(f"{held.state_dir}: no road library ({LIBRARY_FILE}) to clear")
            return 0
        c = held.config
        try:
            library = held.store.load_library(c.vision.spec(), c.vision.capacity)
        except StateError as error:
            raise StateError(f"{path}: {error}; `roverd run` would set it aside at start") from None
        outcome = teaching_data.clear_road(library)
        held.store.write(LIBRARY_FILE, encode_library(library))
        _say(f"{held.state_dir}: {outcome.text}")
    return 0


def run_lineage_reset(args: argparse.Namespace) -> int:
    """Set aside the lineage and its controller: the next evolution start is a fresh lineage."""
    with _Held(args) as held:
        reason = "`roverd lineage reset`: a fresh lineage was asked for"
        moved = []
        for name in (LINEAGE_FILE, CONTROLLER_FILE):
            if held.store.path(name).exists():
                held.store.set_aside(name, SetAside(reason))
                moved.append(name)
        if not moved:
            _say(f"{held.state_dir}: no lineage or controller to set aside; the next evolution "
                 "start is a fresh lineage anyway")
            return 0
        _say(f"{held.state_dir}: {' and '.join(moved)} set aside (renamed *.set-aside-<time>); "
             "the next evolution start is a fresh lineage")
    return 0
