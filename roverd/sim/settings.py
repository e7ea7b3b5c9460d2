"""The simulator's settings: the camera on the rover, the room, the nuisances, the chassis, the operator."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from roverd.core.settings import Section

Seconds = Annotated[float, Field(ge=0.0, le=5.0)]


class SimConfig(Section):
    """The simulated world, camera, rover and operator (docs/simulator.md explains every value)."""

    # camera on the rover
    camera_height_m: float = Field(0.20, gt=0.01, le=2.0)
    camera_tilt_deg: float = Field(20.0, ge=0.0, le=89.0)
    camera_hfov_deg: float = Field(60.0, gt=10.0, le=150.0)
    camera_forward_m: float = Field(0.10, ge=-0.5, le=0.5)
    exposure_s: float = Field(0.0333, gt=0.0, le=0.5)
    # world raster
    raster_m_per_px: float = Field(0.005, ge=0.001, le=0.05)
    floor_margin_m: float = Field(2.5, ge=0.0, le=20.0)
    wall_distance_m: float = Field(4.0, gt=0.5, le=100.0)
    light_spacing_m: tuple[float, float] = (1.2, 2.4)
    hotspot_gain: float = Field(0.6, ge=0.0, le=3.0)
    hotspot_radius_m: float = Field(0.6, gt=0.0, le=10.0)
    # nuisances, each switchable and scaled
    auto_exposure: bool = True
    exposure_jitter: float = Field(0.05, ge=0.0, le=1.0)
    exposure_adapt: float = Field(0.5, ge=0.0, le=1.0)
    white_balance_drift: bool = True
    wb_step: float = Field(0.01, ge=0.0, le=0.5)
    wb_limit: float = Field(0.08, ge=0.0, le=0.5)
    motion_blur: bool = True
    blur_scale: float = Field(1.0, ge=0.0, le=10.0)
    sensor_noise: bool = True
    noise_sigma: float = Field(2.5, ge=0.0, le=50.0)
    # rover kinematics
    max_speed_mps: float = Field(0.25, gt=0.0, le=5.0)
    track_gauge_m: float = Field(0.19, gt=0.01, le=2.0)
    skid_factor: float = Field(1.5, ge=1.0, le=5.0)
    slip_distance: float = Field(0.02, ge=0.0, le=1.0)
    slip_heading_deg: float = Field(2.0, ge=0.0, le=90.0)
    slip_turn: float = Field(0.05, ge=0.0, le=1.0)
    forward_step_m: float = Field(0.05, gt=0.0, le=1.0)
    turn_step_deg: float = Field(7.5, gt=0.0, le=180.0)
    step_s: float = Field(0.3, gt=0.0, le=10.0)
    turn_step_s: float = Field(0.15, gt=0.0, le=10.0)
    # scripted operator
    teacher_lookahead_m: float = Field(0.45, gt=0.0, le=5.0)
    teacher_tolerance_deg: float = Field(10.0, ge=0.0, le=90.0)
    teacher_noise_deg: float = Field(4.0, ge=0.0, le=90.0)
    teacher_noise_corr: float = Field(0.9, ge=0.0, lt=1.0)
    teacher_wrong_rate: float = Field(0.03, ge=0.0, le=1.0)
    placement_noise_m: float = Field(0.02, ge=0.0, le=1.0)
    placement_noise_deg: float = Field(4.0, ge=0.0, le=90.0)
    teacher_max_steps: int = Field(3000, ge=1, le=1_000_000)
    # the operator as a person (roverd/sim/person.py)
    person_reaction_s: float = Field(0.55, ge=0.0, le=5.0)
    person_lookaway_per_min: float = Field(1.0, ge=0.0, le=60.0)
    person_lookaway_s: float = Field(1.0, ge=0.0, le=60.0)
    # the operator's hands on the page (roverd/sim/hands.py)
    person_hands: Literal["touch", "keys", "holding"] = "touch"
    person_two_thumb_share: float = Field(0.0, ge=0.0, le=1.0)
    person_tap_margin_deg: float = Field(7.5, ge=0.0, le=90.0)
    person_tap_s: tuple[Seconds, Seconds] = (0.05, 0.15)
    person_travel_s: tuple[Seconds, Seconds] = (0.15, 0.40)
    # how the person demonstrates: "taps_and_holds" (taps short turns, holds the rest, looks
    # as the rover moves) or "step_by_step" (the thesis's rover moved one step a command:
    # it waits for the rover to stand, looks, and taps one step, forward included)
    person_pace: Literal["taps_and_holds", "step_by_step"] = "taps_and_holds"
    # with [learning] ask_for_help, the coaching person looks when asked and otherwise once in
    # this many seconds (a glance: one judgement); 0: it watches every step as without asking
    person_watch_every_s: float = Field(5.0, ge=0.0, le=3600.0)
    # how it answers a question it disagrees with: "tap" (one step of its judgement) or "hold"
    # (as a watcher presses: held, a short turn tapped, and let go when its judgement differs,
    # watching the rover all the while it holds)
    person_answer: Literal["tap", "hold"] = "tap"
    # evolution's modeled compute on the rover (docs/simulator.md): a cost model by layout,
    # population and cases, from `cost_model` (a file `roverd bench` wrote; empty: the shipped
    # Raspberry Pi 4 figures), or, when this is above 0, a constant rate instead
    evolution_generations_per_s: float = Field(0.0, ge=0.0, le=1_000_000.0)
    cost_model: str = ""
    seed: int = Field(1, ge=0)

    @model_validator(mode="after")
    def _steps_reachable(self) -> SimConfig:
        import math

        forward = self.forward_step_m / self.step_s
        spin_rate = math.radians(self.turn_step_deg) / self.turn_step_s
        spin = spin_rate * self.track_gauge_m * self.skid_factor / 2
        for name, speed, key, seconds in (
            ("forward_step_m", forward, "step_s", self.step_s),
            ("turn_step_deg", spin, "turn_step_s", self.turn_step_s),
        ):
            if speed > self.max_speed_mps:
                raise ValueError(
                    f"{name} needs a track speed of {speed:.3f} m/s in {key}={seconds} s, "
                    f"above max_speed_mps={self.max_speed_mps}; lengthen {key} or shorten the step"
                )
        return self

    @model_validator(mode="after")
    def _spans_ordered(self) -> SimConfig:
        for name, (low, high) in (("person_tap_s", self.person_tap_s),
                                  ("person_travel_s", self.person_travel_s)):
            if low > high:
                raise ValueError(f"{name} = [{low}, {high}]: the shortest comes first; swap them")
        return self
