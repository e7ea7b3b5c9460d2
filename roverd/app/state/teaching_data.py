"""What a person manages of the teaching data: the case list a page reviews, and the edits
(undo, exclude and include, clear cases or road) as they change a case store and road library.

The daemon's control loop carries the edits out on its state (roverd/app/daemon/loops/control.py);
`roverd cases|road|lineage` on a state directory nobody runs (roverd/app/cli/
teaching_cmd.py). Both use these functions, so the page and the command line change the
data the same way.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import TYPE_CHECKING

from roverd.core.remote import CaseEntry as CaseEntry
from roverd.core.remote import CasesMessage as CasesMessage

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases
    from roverd.core.vision import RoadLibrary


@dataclass(frozen=True)
class EditOutcome:
    """What an edit changed: cases removed, cases whose exclusion changed, road samples
    removed, one line for the person (the page's notice, the command's output), and what an
    undo brought back."""

    cases_removed: int = 0
    cases_flagged: int = 0
    road_removed: int = 0
    text: str = ""
    cases_back: int = 0  # brought back by an undo: the cases the removed ones had replaced
    road_back: int = 0

    @property
    def cases_changed(self) -> bool:
        """Whether the case store changed (it must be saved, evolution told)."""
        return bool(self.cases_removed or self.cases_flagged or self.cases_back)

    @property
    def road_changed(self) -> bool:
        """Whether the road library changed (it must be saved, evolution told)."""
        return bool(self.road_removed or self.road_back)


def case_list(cases: TrainingCases, after: int) -> CasesMessage:
    """The stored cases, oldest first, with the thumbnails of the serials above `after` (a
    page has the others already: a serial's thumbnail never changes)."""
    return CasesMessage(
        version=cases.version,
        after=after,
        cases=[
            CaseEntry(
                serial=case.serial,
                command=case.command.letter,
                source=case.source,
                excluded=case.excluded,
                thumb=base64.b64encode(case.thumbnail).decode("ascii") if case.serial > after else "",
            )
            for case in cases.stored()
        ],
    )


def _cases(n: int) -> str:
    return f"{n} case{'' if n == 1 else 's'}"


def _samples(n: int) -> str:
    return f"{n} road sample{'' if n == 1 else 's'}"


def undo_since(cases: TrainingCases, library: RoadLibrary, since: float, seconds: float) -> EditOutcome:
    """Remove the cases recorded at `since` or later and the road samples taken then, and
    bring back what they replaced in a full library: both end as they were at `since`."""
    removed, cases_back = cases.undo_since(since)
    samples, samples_back = library.undo_since(since)
    text = f"undo {seconds:g} s: removed {_cases(removed)} and {_samples(samples)}"
    if cases_back or samples_back:
        back = " and ".join(what for n, what in ((cases_back, _cases(cases_back)),
                                                 (samples_back, _samples(samples_back))) if n)
        text += f"; brought back the {back} {'it' if removed + samples == 1 else 'they'} had replaced"
    return EditOutcome(removed, 0, samples, text, cases_back, samples_back)


def undo_newest(cases: TrainingCases, n: int) -> EditOutcome:
    """Remove the `n` newest cases (of a store read from disk: what they replaced was not
    saved, so it cannot come back, and the text says so)."""
    removed = cases.remove(cases.newest(n))
    return EditOutcome(removed, text=f"removed the {_cases(removed)} stored last (cases they replaced "
                                     "in a full library are not kept, so they do not come back)")


def exclude(cases: TrainingCases, serials: tuple[int, ...], excluded: bool) -> EditOutcome:
    """Exclude the cases `serials` from evolution (or include them again); InputError naming
    serials no case has."""
    changed = cases.exclude(serials, excluded)
    verb = "excluded" if excluded else "included"
    named = ", ".join(map(str, serials))
    if not changed:
        return EditOutcome(text=f"case {named} already {verb}")
    effect = "evolution no longer uses it" if excluded else "evolution uses it again"
    return EditOutcome(cases_flagged=len(changed),
                       text=f"case {', '.join(map(str, changed))} {verb} ({effect})")


def clear_cases(cases: TrainingCases) -> EditOutcome:
    """Remove every case."""
    removed = cases.clear()
    return EditOutcome(removed, text=f"removed all {_cases(removed)}")


def clear_road(library: RoadLibrary) -> EditOutcome:
    """Remove every road sample."""
    removed = library.clear()
    return EditOutcome(road_removed=removed, text=f"removed all {_samples(removed)}")
