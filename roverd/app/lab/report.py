"""The report of one simulated training set: report.md, result.json, controller.json and the
PNGs of roverd.app.lab.charts and roverd.app.lab.pictures (drawn with cv2, no plotting library)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2

from roverd.app.lab.charts import CoachingChart, FitnessChart, Image, draw_fitness_curve, draw_interventions
from roverd.app.lab.pictures import draw_regions, draw_track_map, looks_at
from roverd.errors import InputError
from roverd.sim.track import Track

if TYPE_CHECKING:
    from roverd.app.lab.training_set import TrainingSetResult

FRAME_FILE = "frame_regions.png"
CURVE_FILE = "fitness_curve.png"
MAP_FILE = "track_map.png"
COACHING_FILE = "interventions.png"


def _write_png(path: Path, image: Image) -> None:
    if not cv2.imwrite(str(path), image):
        raise InputError(f"{path}: could not write the image; check the directory is writable")


def render_markdown(result: TrainingSetResult) -> str:
    """report.md for a training set."""
    r = result
    laps = "\n".join(
        f"| {lap.direction} | {len(lap.passed)} / {len(lap.passed) + len(lap.failed)} | "
        f"{', '.join(f'{c} ({why})' for c, why in lap.failed) or 'none'} | {lap.decisions} |"
        for lap in r.laps
    )
    boxes = "\n".join(f"| {i + 1} | {b[0]} | {b[1]} | {b[2]} | {b[3]} | {looks_at(b)} |"
                      for i, b in enumerate(r.boxes))
    presses_detail = (f"{r.teacher_steps} demonstration steps from {r.demonstration_presses} "
                      f"presses held, {sum(r.interventions)} coaching presses")
    coaching = ""
    chart = FitnessChart.of(r)
    curve = chart.shown()
    floors = ", ".join(map(str, r.coaching_floor))
    floor = (f"the same person coaching a rover that drives the rule pressed {floors} times "
             "(the floor)." if r.coaching_floor else "the floor was not measured.")
    if r.interventions:
        coaching = f"""
## Coaching

After the first controller, the operator (a person with a mean reaction time of
{r.reaction_s:g} s) followed the rover over {len(r.interventions)} passes of the training
track and pressed where its own judgement differed from the step the rover began:
{", ".join(map(str, r.interventions))} presses, each held while the judgement agreed.
Against the noise-free rule at the moment each press reacts to, {", ".join(map(str, r.coaching_needed))}
were needed (the rover's step was off the rule where it began, the press on it;
{", ".join(map(str, r.coaching_needed_close)) or "none"} of them with the step within the person's own
misjudgement of the rule there),
{", ".join(map(str, r.coaching_noise))} were noise (the press off the rule) and
{", ".join(map(str, r.coaching_agreeing))} agreeing (a right step the scene changed under);
{floor} What a press drives is stored as a correction and the steps the
rover drove while watched as approvals; evolution ran on through the passes, each better
controller swapped in as it landed. The test laps below are unaided.

![interventions per coaching pass]({COACHING_FILE})
"""
    return f"""# roverd sim: {r.regions} on `{r.track}`, seed {r.seed}

Score: **{r.corners_passed} of {r.corners_total} corners** ({100 * r.success:.2f} %).

| | |
|---|---|
| regions | {r.regions} ({len(r.boxes)} boxes, weights {r.weights}) |
| generations | {r.generations} ({r.generations_while_training} while training cases still arrived) |
| best fitness (Algorithm 2, lower is better) | {r.best_fitness:.4f} |
| coverage of the frame | {100 * r.coverage:.1f} % |
| share of region area in the middle third | {100 * r.middle_third:.1f} % |
| road samples | {r.road_samples} |
| training cases (F, L, R) | {", ".join(str(c) for c in r.case_counts)} |
| evolution started at | {r.evolution_started_at} cases |
| learning profile | {r.profile} |
| operator presses | {r.presses} ({presses_detail}) |
| operator time | {r.teaching_minutes:.1f} simulated minutes |
| coached cases kept | {r.corrections_kept} corrections |
| wall time | {r.seconds:.1f} s (learning after the last case {r.learning_seconds:.2f} s) |
{coaching}
## Test laps (thesis 4.2.3)

Started midway between corners 3 and 4; a failed corner is skipped by placing the rover
centred on the stretch after it.

| lap | corners passed | failed corners (why) | decisions |
|---|---|---|---|
{laps}

![track map]({MAP_FILE})

Orange: first lap, green: second lap; a dot marks each start or re-placement; failed
corners are circled in red.

## Evolved regions

![camera frame with the evolved regions]({FRAME_FILE})

The number in each box is the region's index below; the picture's legend gives each
region's road probability in this frame (the test laps' first view).

| region | x0 | y0 | x1 | y1 | looks at |
|---|---|---|---|---|---|
{boxes}

## Evolution

![fitness curve]({CURVE_FILE})

The best fitness (lower is better) of {curve}; it is measured on the cases
evolution has, so it can rise where they change (the ticks at the bottom).

The controller is saved as `controller.json`; every number above is in `result.json`.
"""


def write_report(
    result: TrainingSetResult,
    out: Path | str,
    track: Track,
    frame_bgr: Image | None = None,
    region_values: Sequence[float] | None = None,
) -> Path:
    """Write report.md, result.json, controller.json and the PNGs into `out`; returns report.md."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"{out}: cannot create the report directory: {error.strerror}") from None
    if result.interventions:
        _write_png(
            out / COACHING_FILE,
            draw_interventions(CoachingChart.of(result), result.coaching_steps),
        )
    _write_png(out / CURVE_FILE, draw_fitness_curve(FitnessChart.of(result)))
    paths = [lap.path for lap in result.laps]
    failed = [c for lap in result.laps for c, _ in lap.failed]
    _write_png(out / MAP_FILE, draw_track_map(track, paths, failed))
    if frame_bgr is not None:
        _write_png(out / FRAME_FILE, draw_regions(frame_bgr, result.boxes, region_values))
    (out / "controller.json").write_text(result.controller_json, encoding="utf-8")
    (out / "result.json").write_text(json.dumps(result.to_dict(full=True), indent=2) + "\n", encoding="utf-8")
    report = out / "report.md"
    report.write_text(render_markdown(result), encoding="utf-8")
    return report
