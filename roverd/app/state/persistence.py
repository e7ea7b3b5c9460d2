"""The state directory: road library, training cases (cell histograms), controller, history.

Every write is atomic: the bytes go to a temporary file in the same directory, which is
fsynced, renamed over the target and the directory fsynced, so a crash at any point leaves
either the old file or the new one. history.json is appended to as well (the few lines a
save adds, fsynced); a line a crash cut short is dropped at restore. At start every file is
restored; one that is corrupt or incompatible with the configuration is moved aside
(`<name>.corrupt-<time>`) with a log line and the daemon starts without it. Nothing is ever
overwritten silently.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from roverd.app.logs import EventLog
from roverd.app.state.fitness_history import FitnessHistory
from roverd.app.state.fitness_history import encode_history as encode_history
from roverd.app.state.state_files import CASES_FILE as CASES_FILE
from roverd.app.state.state_files import CASES_JOURNAL_FILE as CASES_JOURNAL_FILE
from roverd.app.state.state_files import CASES_VERSION as CASES_VERSION
from roverd.app.state.state_files import CONTROLLER_FILE as CONTROLLER_FILE
from roverd.app.state.state_files import FORMAT_VERSION as FORMAT_VERSION
from roverd.app.state.state_files import HISTORY_FILE as HISTORY_FILE
from roverd.app.state.state_files import HISTORY_LIMIT as HISTORY_LIMIT
from roverd.app.state.state_files import LEGACY_CASES_FILE as LEGACY_CASES_FILE
from roverd.app.state.state_files import LIBRARY_FILE as LIBRARY_FILE
from roverd.app.state.state_files import LINEAGE_FILE as LINEAGE_FILE
from roverd.app.state.state_files import LOCK_FILE as LOCK_FILE
from roverd.app.state.state_files import Appended as Appended
from roverd.app.state.state_files import HistoryModel as HistoryModel
from roverd.app.state.state_files import Rewritten as Rewritten
from roverd.app.state.state_files import SetAside as SetAside
from roverd.app.state.state_files import SwapModel as SwapModel
from roverd.app.state.state_files import encode_cases as encode_cases
from roverd.app.state.state_files import encode_legacy_training_cases as encode_legacy_training_cases
from roverd.app.state.state_files import encode_library as encode_library
from roverd.app.state.state_files import encode_training_cases as encode_training_cases
from roverd.app.state.state_files import meta_array as meta_array
from roverd.app.state.state_files import npz_bytes as npz_bytes
from roverd.app.state.state_files import read_npz as read_npz
from roverd.app.state.state_files import stored_spec as stored_spec
from roverd.app.state.state_io import append_durably, atomic_write, fsync_dir
from roverd.core.vision import HistogramSpec
from roverd.errors import RoverError, StateError, StateMismatch

if TYPE_CHECKING:
    from roverd.app.state.case_journal import Replayed
    from roverd.app.state.lineage import Lineage, LineageSpec
    from roverd.core.cases import Replacement, TrainingCases
    from roverd.core.controller import Controller
    from roverd.core.vision import RoadLibrary
    from roverd.ports import CameraSettings


@dataclass
class Restored:
    """What the state directory held at start."""

    library: RoadLibrary | None = None
    library_camera: CameraSettings | None = None  # the settings its newest sample was taken under
    cases: TrainingCases | None = None
    controller: Controller | None = None
    history: FitnessHistory | None = None
    lineage: Lineage | None = None
    lineage_number: int = 0  # the newest lineage number recorded, of one set aside too
    cases_journal: Replayed | None = None  # what the case base and its journal hold
    cases_lost: int = 0  # cases the files held that could not be read back
    cases_lost_reasons: list[str] = field(default_factory=list)  # why: one a damaged record or file
    quarantined: list[Path] = field(default_factory=list)

    @property
    def cases_lost_why(self) -> str:
        """The reasons as one line (the log's field)."""
        return "; ".join(self.cases_lost_reasons)


LogFn = Callable[..., None]
"""What a store says with: the EventLog's call, `log(event, **fields)`."""


class StateStore:
    """Reads and writes the files of one state directory."""

    def __init__(
        self,
        directory: Path,
        log: EventLog,
        before_rename: Callable[[Path], None] | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.log = log
        self.before_rename = before_rename

    def prepare(self) -> None:
        """Create the directory (0700 if new) and remove temporary files of interrupted writes."""
        try:
            self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as error:
            raise StateError(
                f"{self.directory}: cannot create the state directory ({error.strerror}); "
                "pass --state-dir DIR or set [state] dir"
            ) from None
        if not os.access(self.directory, os.W_OK):
            raise StateError(
                f"{self.directory}: state directory is not writable; fix its owner or pass --state-dir DIR"
            )
        for tmp in sorted(self.directory.glob(".*.tmp")):
            # A temp file is an unfinished write; the file it was meant to replace is intact.
            self.log("state_tmp_removed", file=str(tmp), reason="write interrupted before rename")
            tmp.unlink(missing_ok=True)

    def path(self, name: str) -> Path:
        """The path of a state file."""
        return self.directory / name

    def set_aside(self, name: str, data: SetAside, log: LogFn | None = None) -> None:
        """Move the state file `name` aside (`<name>.set-aside-<time>`, if there is one), then
        write what `data` puts in its place, if anything. `log` (the store's by default) says
        what was done; a writer in a thread passes one that hands the lines to the loop."""
        say = log if log is not None else self.log
        if self.path(name).exists():
            self.quarantine(name, data.reason, "set-aside",
                            fix=f"nothing to do; to take it back, move it back to {name} while "
                                "roverd is stopped", log=say)
        if data.then is not None:
            atomic_write(self.path(name), data.then, self.before_rename)
            say("state_saved", file=name, bytes=len(data.then))

    def write(self, name: str, data: bytes | Appended | Rewritten, log: LogFn | None = None) -> None:
        """Atomically replace the state file `name`, or append to it (`Appended`, to the
        file it names), or replace several files in order (`Rewritten`); `log` as for
        `set_aside`."""
        say = log if log is not None else self.log
        if isinstance(data, Appended):
            if data.data:
                target = data.file or name
                append_durably(self.path(target), data.data)
                say("state_saved", file=target, bytes=len(data.data), appended=True)
            return
        for file, content in data.files if isinstance(data, Rewritten) else ((name, data),):
            atomic_write(self.path(file), content, self.before_rename)
            say("state_saved", file=file, bytes=len(content))
        for file in data.removed if isinstance(data, Rewritten) else ():
            if self.path(file).exists():
                self.path(file).unlink()
                fsync_dir(self.directory)
                say("state_removed", file=file, reason="replaced by what was just written")

    def quarantine(
        self, name: str, reason: str, label: str = "corrupt",
        fix: str = "the daemon starts without it; delete the moved file once inspected",
        log: LogFn | None = None,
    ) -> Path:
        """Move a bad state file aside (`<name>.<label>-<time>`) under a name that does not
        exist yet; log it."""
        source = self.path(name)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        target = source.with_name(f"{name}.{label}-{stamp}")
        n = 1
        while target.exists():
            n += 1
            target = source.with_name(f"{name}.{label}-{stamp}-{n}")
        os.replace(source, target)
        fsync_dir(self.directory)
        (log if log is not None else self.log)(
            "state_quarantined",
            level="warning",
            file=str(source),
            moved_to=str(target),
            reason=reason,
            fix=fix,
        )
        return target

    # ------------------------------------------------------------------ loading

    def load_library(self, spec: HistogramSpec, capacity: int) -> RoadLibrary:
        """The stored road library; StateError when unreadable or for another spec."""
        return self.load_library_record(spec, capacity)[0]

    def load_library_record(
        self, spec: HistogramSpec, capacity: int
    ) -> tuple[RoadLibrary, CameraSettings | None]:
        """The stored road library and the camera settings its newest sample was taken under
        (None when the file has none: written before they were recorded, or a bad record, which
        is logged and left out: the samples are kept)."""
        from roverd.core.vision import RoadLibrary
        from roverd.ports import CameraSettings

        path = self.path(LIBRARY_FILE)
        meta, arrays = read_npz(path, "roverd.road_library")
        stored = stored_spec(meta, "histogram spec")
        if stored != spec:
            raise StateError(f"histogram spec {stored} differs from the configured [vision] {spec}")
        if "histograms" not in arrays:
            raise StateError("no histograms array")
        try:
            library = RoadLibrary.from_histograms(spec, arrays["histograms"], capacity)
        except RoverError as error:
            raise StateError(str(error)) from None
        camera = None
        if meta.get("camera") is not None:
            try:
                camera = CameraSettings.from_dict(meta["camera"])
            except RoverError as error:
                self.log("state_record_dropped", level="warning", file=str(path), record="camera",
                         reason=str(error), fix="the road samples are kept; the next sample records "
                         "the camera settings again")
        return library, camera

    def load_cases(
        self,
        per_command: int,
        min_per_command: int,
        replacement: Replacement = "oldest",
        coached_per_command: int = 0,
        spec: HistogramSpec | None = None,
    ) -> TrainingCases:
        """The stored training cases (the case base and its journal); StateError when they are
        unreadable or binned for another spec.

        A version-1 file (PNG frames) is read by binning its frames under `spec`; with what the
        files hold and what they lost: roverd.app.state.case_files.load_journaled_cases.
        """
        from roverd.app.state.case_files import load_journaled_cases

        return load_journaled_cases(self, per_command, min_per_command, replacement,
                                    coached_per_command, spec)[0]

    def has_cases(self) -> bool:
        """True when the directory holds training cases: a base (cases.base, or an older
        cases.npz) or a journal, whose records stand alone."""
        return any(self.path(name).exists() for name in (CASES_FILE, LEGACY_CASES_FILE, CASES_JOURNAL_FILE))

    def load_controller(self) -> Controller:
        """The stored controller; StateError when unreadable."""
        from roverd.core.controller import Controller

        try:
            text = self.path(CONTROLLER_FILE).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise StateError(f"unreadable ({error})") from None
        try:
            return Controller.from_json(text)
        except RoverError as error:
            raise StateError(str(error)) from None
        except (ValueError, KeyError, TypeError) as error:
            raise StateError(f"not a controller ({type(error).__name__}: {error})") from None

    def load_history(self) -> FitnessHistory:
        """The stored history, validated line by line and field by field; StateError naming
        the bad line and field."""
        try:
            text = self.path(HISTORY_FILE).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise StateError(f"unreadable ({error})") from None
        history = FitnessHistory.decode(text)
        if history.torn_line:
            self.log("state_line_dropped", level="warning", file=str(self.path(HISTORY_FILE)),
                     line=history.torn_line, reason="cut short by a crash while it was appended",
                     fix="nothing to do: the next save writes the file in full")
        return history

    def load_lineage(self) -> Lineage:
        """The stored evolution lineage; StateError when unreadable."""
        from roverd.app.state.lineage import Lineage

        try:
            data = self.path(LINEAGE_FILE).read_bytes()
        except OSError as error:
            raise StateError(f"unreadable ({error})") from None
        try:
            return Lineage.from_npz(data, LINEAGE_FILE)
        except RoverError as error:
            raise StateError(str(error)) from None

    def check_lineage(self, lineage: Lineage, configured: LineageSpec) -> Lineage:
        """`lineage` when it was evolved under the `configured` spec; StateMismatch naming
        every difference otherwise. A lineage saved without its spec (an older roverd) is
        judged by what it shows, its regions and population, and carries on under the
        configured spec when they match."""
        if lineage.spec is not None:
            changed = lineage.spec.differences(configured, LINEAGE_FILE)
            if changed:
                raise StateMismatch(f"evolved under other settings: {'; '.join(changed)}")
            return lineage
        changed = configured.unrecorded_differences(lineage, LINEAGE_FILE)
        if changed:
            raise StateMismatch(f"saved without its settings (by an older roverd), and what it shows "
                                f"differs: {'; '.join(changed)}")
        self.log("lineage_settings_unrecorded", level="warning", file=str(self.path(LINEAGE_FILE)),
                 lineage=lineage.name, checked="regions, population",
                 reason="saved by an older roverd without its settings; its regions and population "
                        "match [evolution], so it carries on under the configured settings")
        lineage.spec = configured
        return lineage

    def _set_aside_numbers(self) -> int:
        """The newest number of the lineages set aside here (0 when none is readable): a fresh
        lineage is numbered after them even when none was saved since."""
        from roverd.app.state.lineage import Lineage

        newest = 0
        for path in self.directory.glob(f"{LINEAGE_FILE}.set-aside-*"):
            try:
                newest = max(newest, Lineage.from_npz(path.read_bytes(), path.name).number)
            except (OSError, RoverError):
                continue
        return newest

    def restore(
        self,
        spec: HistogramSpec,
        capacity: int,
        per_command: int,
        min_per_command: int,
        replacement: Replacement = "oldest",
        coached_per_command: int = 0,
        lineage_spec: LineageSpec | None = None,
    ) -> Restored:
        """Load every state file; a bad one is quarantined and left out. A lineage evolved
        under another spec than `lineage_spec` is set aside (`<name>.set-aside-<time>`)."""
        from roverd.app.state.case_files import restore_cases

        restored = Restored()
        restore_cases(self, restored, per_command, min_per_command, replacement, coached_per_command, spec)

        def library() -> RoadLibrary:
            loaded, restored.library_camera = self.load_library_record(spec, capacity)
            return loaded

        def lineage() -> Lineage:
            loaded = self.load_lineage()
            restored.lineage_number = loaded.number
            return loaded if lineage_spec is None else self.check_lineage(loaded, lineage_spec)

        loaders: list[tuple[str, Callable[[], Any], str]] = [
            (LIBRARY_FILE, library, "library"),
            (CONTROLLER_FILE, self.load_controller, "controller"),
            (HISTORY_FILE, self.load_history, "history"),
            (LINEAGE_FILE, lineage, "lineage"),
        ]
        for name, load, attribute in loaders:
            if not self.path(name).exists():
                continue
            try:
                value = load()
            except StateMismatch as error:
                fix = ("a fresh lineage starts under the configured settings; to carry this one on, "
                       "set them back and move the file back to its name")
                restored.quarantined.append(self.quarantine(name, str(error), "set-aside", fix))
                continue
            except StateError as error:
                restored.quarantined.append(self.quarantine(name, str(error)))
                continue
            except Exception as error:  # a file must never stop the daemon from starting
                restored.quarantined.append(self.quarantine(name, f"{type(error).__name__}: {error}"))
                continue
            setattr(restored, attribute, value)
        restored.lineage_number = max(restored.lineage_number, self._set_aside_numbers())
        self.log(
            "state_restored",
            dir=str(self.directory),
            road=len(restored.library) if restored.library is not None else 0,
            cases=list(restored.cases.counts) if restored.cases is not None else [0, 0, 0],
            controller=restored.controller is not None,
            generation=restored.lineage.generation if restored.lineage is not None else 0,
            quarantined=len(restored.quarantined),
            cases_lost=restored.cases_lost,
            **({"cases_lost_why": restored.cases_lost_why} if restored.cases_lost else {}),
        )
        return restored
