"""The page's words for a mode change, a press that taught nothing, a full road library and a
controller swapped in or restored (the log keeps the machine's)."""

from __future__ import annotations

from roverd.core.mode_events import Mode, ModeChanged, Untaught

MODE_NAMES = {
    Mode.IDLE: "Idle", Mode.TRAIN_VISION: "Train Vision", Mode.TRAINING: "Training",
    Mode.AUTONOMOUS: "Autonomous", Mode.ESTOP: "STOP",
}  # as the page's buttons name them
WHAT_TO_DO = {
    Mode.IDLE: "drive by hand; nothing is recorded",
    Mode.TRAIN_VISION: "drive over the road to sample it",
    Mode.TRAINING: "drive along the road as the rover should; every step is a lesson",
    Mode.ESTOP: "the rover is stopped; press Reset when it is safe",
}


def road_full_notice(capacity: int) -> str:
    """What a person reads in Train Vision once the road library holds all it can."""
    return (f"Train Vision: the road library is full ({capacity} of {capacity}); more driving replaces "
            "its oldest samples. Choose Training next")


def mode_notice(change: ModeChanged, coaching: bool, road: tuple[int, int] = (0, 1)) -> str:
    """What a person reads when the mode changed: what happened, by whom, and what to do now.
    `coaching`: a press in Autonomous corrects the rover (else it takes over to Idle);
    `road`: the road library's samples and capacity (a full one needs no more driving over)."""
    if change.cause == "stop":
        who = f" by {change.detail}" if change.detail else ""
        return f"STOP pressed{who}: {WHAT_TO_DO[Mode.ESTOP]}"
    if change.cause == "reset":
        who = f" by {change.detail}" if change.detail else ""
        return f"STOP released{who}: Idle now; choose a mode to go on"
    if change.cause == "unwatched":
        why = f" ({change.detail})" if change.detail else ""
        return f"Autonomous stopped: nobody is watching{why}; choose Auto again to go on"
    if change.cause == "takeover":
        return "Idle: you took over from Autonomous and drive by hand"
    if change.new is Mode.TRAIN_VISION and road[0] >= road[1]:
        return road_full_notice(road[1])
    if change.new is Mode.AUTONOMOUS:
        press = "hold a direction to correct it" if coaching else "press a direction to take over"
        return f"Autonomous: the rover drives itself; {press}"
    return f"{MODE_NAMES[change.new]}: {WHAT_TO_DO[change.new]}"


UNTAUGHT_WHY = {
    "no step": "let go before its step began; hold until the rover moves",
    "refused": "driving was blocked by a fault; see the notice",
}


def untaught_notice(untaught: Untaught) -> str:
    """What a person reads when a press stored no case: which press, and what to do."""
    return f"{untaught.command.name.capitalize()} taught nothing: {UNTAUGHT_WHY[untaught.reason]}"


def swap_line(generation: int, error: float, cases: int, *, rescored: bool, restored: bool) -> str:
    """The routine line of a controller swapped in: new (evolved further), or the one in use
    scored again on the cases now (`rescored`; `restored`: the one read back at start). The
    fitness is an error: 0 is perfect, and it rises when harder cases arrive."""
    score = f"error {error:.3f} on {cases} case{'' if cases == 1 else 's'} (lower is better)"
    if rescored:
        which = "the restored controller" if restored else "the controller in use"
        return f"{which} (generation {generation}), scored on the cases now: {score}"
    return f"new controller: generation {generation}, {score}"


def restored_notice(generation: object, lineage: object, error: float) -> str:
    """What a person reads when the daemon started with the controller it saved."""
    return (f"restored the saved controller (lineage {lineage}, generation {generation}, error "
            f"{error:.3f} on the cases it was saved with): Auto is ready")
