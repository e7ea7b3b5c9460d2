"""Typed configuration: config.toml loaded with tomllib into frozen pydantic models.

Every section rejects unknown keys. `load_config` raises ConfigError whose message lists
every problem with its TOML key path and what is allowed.
"""

from __future__ import annotations

import ipaddress
import re
import socket
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from roverd.core.vision import HistogramSpec
from roverd.errors import ConfigError

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config.toml"


class Section(BaseModel):
    """Base of every config section: frozen, unknown keys rejected, no booleans as numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_as_number(cls, value: Any, info: ValidationInfo) -> Any:
        # TOML has real booleans; `port = true` must not become port 1.
        if isinstance(value, bool) and info.field_name is not None:
            annotation = cls.model_fields[info.field_name].annotation
            if annotation is not bool:
                raise ValueError(f"expected a {_kind_of(annotation)}, got the boolean {str(value).lower()}")
        return value


def _kind_of(annotation: Any) -> str:
    return {int: "whole number", float: "number", str: "string"}.get(annotation, "value of another type")


class VisionConfig(Section):
    space: Literal["hsv", "bgr", "lab", "ycrcb", "hls", "rgb", "luv", "gray"] = "hsv"
    channels: tuple[int, ...] = (0, 1)
    bins: tuple[int, ...] = (30, 32)
    ranges: tuple[tuple[int, int], ...] = ((0, 180), (0, 256))
    capacity: int = Field(30, ge=1, le=1000)
    patch: int = Field(50, ge=4, le=480)

    @model_validator(mode="after")
    def _spec_valid(self) -> VisionConfig:
        self.spec()
        return self

    def spec(self) -> HistogramSpec:
        """The histogram spec these settings describe (InputError when inconsistent)."""
        return HistogramSpec(self.space, self.channels, self.bins, self.ranges)


class CasesConfig(Section):
    per_command: int = Field(15, ge=1, le=1000)
    min_per_command: int = Field(10, ge=1, le=1000)
    replacement: Literal["oldest", "spread", "first"] = "spread"
    coached_per_command: int = Field(40, ge=0, le=1000)

    @model_validator(mode="after")
    def _min_fits(self) -> CasesConfig:
        if self.min_per_command > self.per_command:
            raise ValueError(
                f"min_per_command ({self.min_per_command}) must be <= per_command "
                f"({self.per_command}): evolution could never start"
            )
        return self


class EvolutionConfig(Section):
    regions: str = "fixed10"
    population: int = Field(75, ge=4, le=10000)
    generations: int = Field(300, ge=1, le=100000)
    tournament: int = Field(3, ge=2, le=100)
    mutation_rate: float = Field(0.2, ge=0.0, le=1.0)
    mutation_step: float = Field(0.5, gt=0.0, le=10.0)
    coordinate_step: int = Field(1, ge=1, le=31)
    optimiser: Literal["ga", "self_adaptive"] = "ga"
    elitism: int = Field(2, ge=0, le=100)
    weight_init: float = Field(1.0, gt=0.0, le=100.0)
    weights: Literal["evolve", "backprop"] = "evolve"
    backprop_iterations: int = Field(40, ge=1, le=10000)
    backprop_rate: float = Field(0.5, gt=0.0, le=100.0)
    chunk_generations: int = Field(10, ge=1, le=100000)
    seed: int = Field(1, ge=0)

    @field_validator("regions")
    @classmethod
    def _regions_known(cls, value: str) -> str:
        from roverd.core.regions import RegionLayout

        RegionLayout.parse(value)
        return value


class LearningConfig(Section):
    """Which learning profile fills the keys a file leaves out, and the roverd profile's levers."""

    profile: Literal["thesis", "roverd"] = "roverd"
    mirror: bool = True
    coaching: bool = True
    approval_window_s: float = Field(30.0, ge=0.0, le=3600.0)
    coaching_laps: int = Field(3, ge=0, le=1000)
    coaching_generations: int = Field(100, ge=0, le=100000)
    hysteresis: float = Field(0.0, ge=0.0, le=1.0)
    reversal_forward: bool = True


_HOST_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


def check_host(host: str) -> str:
    """`host` if it is a literal IP address or a host name that resolves; ValueError otherwise."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    labels = host.rstrip(".").split(".")
    if not host or len(host) > 253 or not all(_HOST_LABEL.match(label) for label in labels):
        raise ValueError(
            f"{host!r} is neither an IP address nor a host name; use e.g. 0.0.0.0 (every "
            "interface), 127.0.0.1 or a name such as rover.local"
        )
    try:
        socket.getaddrinfo(host, None)
    except (OSError, UnicodeError) as error:
        raise ValueError(f"host name {host!r} does not resolve ({error}); use an IP address") from None
    return host


class RemoteConfig(Section):
    """The phone page and websocket, the BLE remote, pairing and dead-man limits (docs/remote.md)."""

    host: str = "0.0.0.0"
    port: int = Field(8080, ge=0, le=65535)
    enabled: tuple[Literal["web", "ble"], ...] = ("web",)
    hold_timeout_s: float = Field(0.3, gt=0.0, le=5.0)
    max_message_bytes: int = Field(1024, ge=64, le=1_048_576)
    max_messages_per_s: float = Field(40.0, gt=0.0, le=10_000.0)
    jpeg_quality: int = Field(70, ge=10, le=100)
    frame_rate: float = Field(10.0, gt=0.0, le=60.0)
    allowed_origins: tuple[str, ...] = ()
    max_connections: int = Field(32, ge=1, le=1000)
    max_connections_per_address: int = Field(8, ge=1, le=1000)
    ble_name: str = ""
    ble_address: str = ""
    ble_reconnect_max_s: float = Field(10.0, gt=0.0, le=600.0)

    @field_validator("host")
    @classmethod
    def _host_usable(cls, value: str) -> str:
        return check_host(value)


class CameraConfig(Section):
    """Where frames come from: "sim", a device index ("0"), a device path or a GStreamer string."""

    source: str = "sim"
    width: int = Field(640, ge=16, le=4096)
    height: int = Field(480, ge=16, le=4096)
    fps: float = Field(30.0, gt=0.0, le=240.0)
    stale_after_s: float = Field(0.5, gt=0.0, le=60.0)
    reopen_initial_s: float = Field(0.5, gt=0.0, le=60.0)
    reopen_max_s: float = Field(8.0, gt=0.0, le=600.0)

    @model_validator(mode="after")
    def _backoff_ordered(self) -> CameraConfig:
        if self.reopen_max_s < self.reopen_initial_s:
            raise ValueError(
                f"reopen_max_s ({self.reopen_max_s}) must be >= reopen_initial_s ({self.reopen_initial_s})"
            )
        return self


WheelSpeeds = tuple[Annotated[int, Field(ge=-255, le=255)], Annotated[int, Field(ge=-255, le=255)]]


class DriveConfig(Section):
    """Step-wise driving: wheel speeds (left, right) per command, step length and rate."""

    forward: WheelSpeeds = (160, 160)
    left: WheelSpeeds = (-140, 140)
    right: WheelSpeeds = (140, -140)
    step_s: float = Field(0.3, gt=0.0, le=10.0)
    turn_step_s: float = Field(0.15, gt=0.0, le=10.0)
    decision_interval_s: float = Field(0.5, gt=0.0, le=10.0)

    @model_validator(mode="after")
    def _step_fits(self) -> DriveConfig:
        for name, value in (("step_s", self.step_s), ("turn_step_s", self.turn_step_s)):
            if value > self.decision_interval_s:
                raise ValueError(
                    f"{name} ({value}) must be <= decision_interval_s ({self.decision_interval_s})"
                )
        return self


class RuntimeConfig(Section):
    """Lifecycle and supervision of the daemon's loops."""

    grace_s: float = Field(3.0, gt=0.0, le=120.0)
    watchdog_interval_s: float = Field(0.1, gt=0.0, le=10.0)
    loop_lag_limit_s: float = Field(0.25, gt=0.0, le=10.0)
    status_interval_s: float = Field(0.25, gt=0.0, le=60.0)
    save_delay_s: float = Field(1.0, ge=0.0, le=600.0)


class StateConfig(Section):
    """The state directory; empty: $STATE_DIRECTORY (systemd) or ~/.local/state/roverd."""

    dir: str = ""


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


class LinkConfig(Section):
    """The motor link to the Arduino: transport, timing of heartbeat and loss, reconnect backoff."""

    kind: Literal["sim", "serial", "ble"] = "sim"
    port: str = "/dev/ttyACM0"
    baud: int = Field(115200, ge=1200, le=2_000_000)
    ble_name: str = "roverd-motor"
    ble_address: str = ""
    heartbeat_s: float = Field(0.1, gt=0.0, le=0.45)
    reply_timeout_s: float = Field(0.3, gt=0.0, le=10.0)
    probe_interval_s: float = Field(1.0, gt=0.0, le=60.0)
    handshake_timeout_s: float = Field(3.0, gt=0.0, le=60.0)
    max_outstanding: int = Field(4, ge=1, le=5)
    reconnect_initial_s: float = Field(0.2, gt=0.0, le=60.0)
    reconnect_max_s: float = Field(5.0, gt=0.0, le=600.0)
    connect_timeout_s: float = Field(10.0, gt=0.0, le=120.0)

    @model_validator(mode="after")
    def _backoff_ordered(self) -> LinkConfig:
        if self.reconnect_initial_s > self.reconnect_max_s:
            raise ValueError(
                f"reconnect_initial_s ({self.reconnect_initial_s}) must be <= "
                f"reconnect_max_s ({self.reconnect_max_s})"
            )
        return self


class RoverConfig(BaseModel):
    """The whole configuration file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vision: VisionConfig = VisionConfig()
    learning: LearningConfig = LearningConfig()
    cases: CasesConfig = CasesConfig()
    evolution: EvolutionConfig = EvolutionConfig()
    remote: RemoteConfig = RemoteConfig()
    camera: CameraConfig = CameraConfig()
    drive: DriveConfig = DriveConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    state: StateConfig = StateConfig()
    sim: SimConfig = SimConfig()
    link: LinkConfig = LinkConfig()


Profile = Literal["thesis", "roverd"]
PROFILE_NAMES: tuple[Profile, ...] = ("thesis", "roverd")

# The keys a learning profile decides when a file leaves them out, section by section.
# `thesis` is the thesis's rules exactly; `roverd` is the models' own defaults for the same
# keys, chosen by measurement (docs/experiment.md, "The roverd profile").
_THESIS_PROFILE: dict[str, dict[str, Any]] = {
    "learning": {
        "mirror": False, "coaching": False, "approval_window_s": 0.0, "coaching_laps": 0,
        "coaching_generations": 0, "hysteresis": 0.0, "reversal_forward": False,
    },
    "cases": {"per_command": 15, "replacement": "oldest", "coached_per_command": 0},
    "evolution": {"mutation_step": 0.1, "coordinate_step": 2, "optimiser": "ga"},
}


def _model_defaults(keys: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The same keys with the config models' own defaults (the roverd profile's values)."""
    sections = {name: field.annotation for name, field in RoverConfig.model_fields.items()}
    return {
        section: {key: sections[section].model_fields[key].default for key in values}  # type: ignore[union-attr]
        for section, values in keys.items()
    }


PROFILES: dict[Profile, dict[str, dict[str, Any]]] = {
    "thesis": _THESIS_PROFILE,
    "roverd": _model_defaults(_THESIS_PROFILE),
}


def apply_profile(
    data: dict[str, Any], profile: Profile | None = None, default: Profile = "roverd"
) -> dict[str, Any]:
    """The TOML document with every profile key it leaves out filled from the profile.

    The profile is `profile` when given (a command-line --profile), else the file's
    `[learning] profile`, else `default` (the command's own: roverd for run and sim, thesis
    for experiment). A key the file sets always wins, so an ablation changes one lever.
    """
    learning = data.get("learning")
    named = learning.get("profile") if isinstance(learning, dict) else None
    chosen = profile or named or default
    if chosen not in PROFILES:
        return data  # validation reports the bad profile name with its key path
    out = {key: dict(value) if isinstance(value, dict) else value for key, value in data.items()}
    for section, keys in PROFILES[chosen].items():
        current = out.setdefault(section, {})
        if not isinstance(current, dict):
            continue  # validation reports a section that is not a table
        for key, value in keys.items():
            current.setdefault(key, value)
    out["learning"]["profile"] = chosen
    return out


def _key_path(loc: tuple[int | str, ...]) -> str:
    return ".".join(str(part) for part in loc) or "(top level)"


def describe_errors(error: ValidationError, source: str) -> list[str]:
    """One line per problem: `FILE: key.path: what is wrong (what is allowed)`."""
    lines = []
    for item in error.errors():
        path = _key_path(item["loc"])
        kind = item["type"]
        if kind == "extra_forbidden":
            parent = _key_path(item["loc"][:-1])
            what = f"unknown key; remove it or check the spelling (section {parent})"
        else:
            what = item["msg"].removeprefix("Value error, ")
            if "input" in item and kind != "missing" and not isinstance(item["input"], dict):
                what += f" (got {item['input']!r})"
        lines.append(f"{source}: {path}: {what}")
    return lines


def parse_config(
    data: dict[str, Any],
    source: str = "<config>",
    *,
    profile: Profile | None = None,
    default_profile: Profile = "roverd",
) -> RoverConfig:
    """Validate a parsed TOML document under a learning profile; ConfigError lists every problem."""
    try:
        return RoverConfig.model_validate(apply_profile(data, profile, default_profile))
    except ValidationError as error:
        raise ConfigError("\n".join(describe_errors(error, source))) from None


def profile_defaults(profile: Profile) -> RoverConfig:
    """The built-in defaults under a learning profile (`roverd` gives `RoverConfig()`)."""
    return parse_config({}, f"profile {profile}", profile=profile)


def load_config(
    path: Path | str | None = None,
    *,
    profile: Profile | None = None,
    default_profile: Profile = "roverd",
) -> RoverConfig:
    """Load and validate a config file (the shipped config.toml when path is None).

    An installed package has no config.toml beside it; with no path it then uses the
    built-in defaults, which equal the shipped file's values (a test holds them equal).
    `profile` and `default_profile` choose the learning profile as `apply_profile` says.
    """
    if path is None and not DEFAULT_CONFIG.exists():
        return parse_config({}, "built-in defaults", profile=profile, default_profile=default_profile)
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file; pass --config FILE") from None
    except UnicodeDecodeError as error:
        raise ConfigError(
            f"{path}: the byte at offset {error.start} (0x{error.object[error.start]:02x}) is not UTF-8; "
            "save the file as UTF-8 text"
        ) from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read: {error.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return parse_config(data, str(path), profile=profile, default_profile=default_profile)
