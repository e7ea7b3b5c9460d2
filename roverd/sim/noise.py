"""Coaching against the noise-free rule: looks off it, and each press needed, noise or agreeing."""

from __future__ import annotations

from dataclasses import dataclass, field

from roverd.core.commands import Command


@dataclass
class NoiseTally:
    """One coaching pass against the noise-free rule (`Teacher.intended`). Looks are
    judgements, one every step or `look_s`; a press is one gesture (a held button counts
    once however many looks it lasts).

    A press is judged against the rule at the pose of the look it reacts to; the rover's step
    against the rule at the pose where that step began (where the rover decided it: it
    stands between steps, so that is its decision frame's pose). Each press is exactly one of:
    - needed: the rover's step differed from the rule where it began (or no step was seen),
      and the press agrees with the rule;
    - noise: the press differs from the rule (the person's own misjudgement or wrong button);
    - agreeing: the press agrees with the rule and the rover's step agreed with it where it
      began: the scene changed under a right step (a look after the step, before the next
      decision), and the rover would have decided afresh at its next step.
    So a rover that drives the rule exactly gets no needed press, whoever coaches it.

    `needed_close` counts the needed presses whose step the rule would have said at its
    start had the person misjudged the scene by at most their own misjudgement's spread
    (`Teacher.margin_deg` up to `[sim] teacher_noise_deg`): steps a person's own presses
    there would have taught now and then.
    """

    looks: int = 0  # judgements made
    differed: int = 0  # of those, the ones that differed from the noise-free rule (looks, not presses)
    needed: int = 0
    noise: int = 0
    agreeing: int = 0
    needed_close: int = 0
    needed_at: list[float] = field(default_factory=list)  # arc length (m) of each needed press

    def judged(self, judged: Command, intended: Command) -> None:
        """One more judgement, `judged`, where the noise-free rule says `intended`."""
        self.looks += 1
        self.differed += int(judged != intended)

    def pressed(
        self, pressed: Command, step: Command | None, step_rule: Command | None, intended: Command, s: float,
        close: bool = False,
    ) -> None:
        """A press of `pressed` where the noise-free rule says `intended`, at arc length `s`
        of the pass, against the rover's step `step` (None: none seen), which the rule said
        `step_rule` where it began; `close`: within the person's misjudgement of the rule there."""
        if pressed != intended:
            self.noise += 1
        elif step is None or step != step_rule:
            self.needed += 1
            self.needed_close += int(close and step is not None)
            self.needed_at.append(round(s, 3))
        else:
            self.agreeing += 1

    @property
    def presses(self) -> int:
        """Presses sorted: needed + noise + agreeing."""
        return self.needed + self.noise + self.agreeing
