"""Typed configuration: config.toml loaded with tomllib into the layers' frozen pydantic sections.

Each layer owns its sections (`roverd.core.settings`, `roverd.adapters.settings`,
`roverd.sim.settings`); this module keeps the daemon's own (runtime, state), the aggregate
`RoverConfig`, the learning profiles and the loading. Every section rejects unknown keys.
`load_config` raises ConfigError whose message lists every problem with its TOML key path
and what is allowed.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from roverd.adapters.settings import CameraConfig, LinkConfig, RemoteConfig, check_host
from roverd.core.settings import (
    CasesConfig,
    DriveConfig,
    EvolutionConfig,
    LearningConfig,
    Section,
    VisionConfig,
)
from roverd.errors import ConfigError
from roverd.sim.settings import SimConfig

__all__ = [  # the sections live with their layers; the aggregate and the loading live here
    "CameraConfig", "CasesConfig", "DriveConfig", "EvolutionConfig", "LearningConfig",
    "LinkConfig", "RemoteConfig", "RoverConfig", "RuntimeConfig", "Section", "SimConfig",
    "StateConfig", "VisionConfig", "check_host", "load_config", "parse_config",
]

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config.toml"


class RuntimeConfig(Section):
    """Lifecycle and supervision of the daemon's loops."""

    grace_s: float = Field(3.0, gt=0.0, le=120.0)
    watchdog_interval_s: float = Field(0.1, gt=0.0, le=10.0)
    loop_lag_limit_s: float = Field(0.25, gt=0.0, le=10.0)
    status_interval_s: float = Field(0.25, gt=0.0, le=60.0)
    save_delay_s: float = Field(1.0, ge=0.0, le=600.0)
    # the training cases are saved at most this often while running (a stop saves at once): cases that
    # coaching replaces within it never reach the SD card (docs/daemon.md, persistence)
    case_save_interval_s: float = Field(10.0, ge=0.0, le=3600.0)
    # the controller and the lineage are saved at most this often while running (a stop saves
    # at once): coaching's hot swaps, several a second, are one write each per interval
    learning_save_interval_s: float = Field(30.0, ge=0.0, le=3600.0)
    # "debug" also writes the motor gate's every drive and step-end stop to the log (the
    # journal): two lines a step, most of what driving logs (docs/daemon.md, Logs)
    log_level: Literal["info", "debug"] = "info"


class StateConfig(Section):
    """The state directory; empty: $STATE_DIRECTORY (systemd) or ~/.local/state/roverd."""

    dir: str = ""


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
        "hysteresis": 0.0, "reversal_forward": False, "press_lag_s": 0.0, "ask_for_help": False,
        "turn_until_road": 0.0, "turn_until_road_starts": False,
    },
    "cases": {"per_command": 15, "replacement": "oldest", "coached_per_command": 0},
    "evolution": {"mutation_step": 0.1, "coordinate_step": 2, "optimiser": "ga", "generations_per_case": 0},
    "drive": {"whole_step_per_press": True},  # the thesis's remote sent commands, a whole step each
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
    missing_hint: str = "pass --config FILE with an existing file",
) -> RoverConfig:
    """Load and validate a config file (the shipped config.toml when path is None).

    An installed package has no config.toml beside it; with no path it then uses the
    built-in defaults, which equal the shipped file's values (a test holds them equal).
    `profile` and `default_profile` choose the learning profile as `apply_profile` says;
    `missing_hint` ends the error for a file that does not exist (how the caller takes one).
    """
    if path is None and not DEFAULT_CONFIG.exists():
        return parse_config({}, "built-in defaults", profile=profile, default_profile=default_profile)
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file; {missing_hint}") from None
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
