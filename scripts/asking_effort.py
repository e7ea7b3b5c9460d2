#!/usr/bin/env python3
"""Draws docs/asking-effort.png: success against the person's effort, one mark per run.

Usage: `scripts/asking_effort.py OUT.png LABEL=EXPERIMENT.json ...`, each JSON what
`roverd experiment --json` printed (a list, one object per configuration). Left: success
against the coaching presses plus put-backs a set; right: against the person's looking time a
set (seconds). One colour per configuration and number of sets, each mark named by its run's
label.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

W, H, PAD = 520, 380, 60
COLOURS = [(200, 90, 30), (40, 140, 230), (60, 170, 60), (160, 60, 160)]


def _panel(points: list[tuple[str, int, float, float]], title: str, unit: str) -> np.ndarray:
    img = np.full((H, W, 3), 255, np.uint8)
    xs = [p[2] for p in points] or [1.0]
    x_max = max(xs) * 1.1 or 1.0
    y_lo, y_hi = min(80.0, min((p[3] for p in points), default=80.0) - 2), 100.0

    def at(x: float, y: float) -> tuple[int, int]:
        return (int(PAD + (W - 2 * PAD) * x / x_max),
                int(H - PAD - (H - 2 * PAD) * (y - y_lo) / (y_hi - y_lo)))

    cv2.line(img, at(0, y_lo), at(x_max, y_lo), (0, 0, 0), 1)
    cv2.line(img, at(0, y_lo), at(0, y_hi), (0, 0, 0), 1)
    for y in range(int(np.ceil(y_lo)), 101, 5):
        cv2.putText(img, f"{y}%", (8, at(0, y)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.line(img, at(0, y), at(x_max, y), (225, 225, 225), 1)
    for k in range(5):
        x = x_max * k / 4
        cv2.putText(img, f"{x:.0f}", (at(x, y_lo)[0] - 10, H - PAD + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1)
    cv2.line(img, at(0, 97.0), at(x_max, 97.0), (0, 0, 200), 1)  # the target
    cv2.putText(img, title, (PAD, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(img, unit, (W // 2 - 60, H - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    for i, (label, colour, x, y) in enumerate(points):
        tone = COLOURS[colour % len(COLOURS)]
        cv2.circle(img, at(x, y), 5, tone, -1)
        # marks lie close together: a number beside each (alternately above and below), named
        # in the legend
        cv2.putText(img, str(i + 1), (at(x, y)[0] + 4, at(x, y)[1] + (-8 if i % 2 else 18)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, tone, 1)
        cv2.putText(img, f"{i + 1} {label}", (PAD + 10, H - PAD - 12 - 16 * (len(points) - 1 - i)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.42, tone, 1)
    return img


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    out, runs = Path(argv[0]), argv[1:]
    configs: dict[str, int] = {}
    colours: dict[tuple[str, int], int] = {}
    effort, looking = [], []
    for run in runs:
        label, _, path = run.partition("=")
        for row in json.loads(Path(path).read_text(encoding="utf-8")):
            configs.setdefault(row["config"], len(configs))
            colour = colours.setdefault((row["config"], int(row.get("sets", 0))), len(colours))
            success = 100.0 * row["success"]
            name = label if len(configs) == 1 else f"{label} {row['config']}"
            effort.append((name, colour, float(row["coaching_effort"]), success))
            looking.append((name, colour, float(row["person_look_s"]), success))
    picture = np.hstack([_panel(effort, "success against presses + put-backs a set", "presses + put-backs"),
                         _panel(looking, "success against looking time a set", "seconds looking")])
    cv2.imwrite(str(out), picture)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
