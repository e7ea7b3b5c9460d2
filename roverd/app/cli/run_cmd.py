"""`roverd run [--config FILE] [--sim [--track NAME|FILE]] [--state-dir DIR] [--port N]`: the daemon."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import functools
import math
import os
import shlex
import signal
import socket
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from roverd.app.cli.arguments import config_choice, config_name
from roverd.app.config import RoverConfig, load_config
from roverd.app.daemon.runtime import Runtime
from roverd.app.daemon.sdnotify import Notifier
from roverd.app.daemon.shared import Devices
from roverd.app.logs import EventLog, format_event, route_logging
from roverd.app.state.persistence import StateStore
from roverd.app.state.state_io import StateLock, default_state_dir
from roverd.errors import ConfigError, TrackError
from roverd.workers import tune_malloc

if TYPE_CHECKING:
    from roverd.sim.devices import SimBody
    from roverd.sim.track import Track

SIM_TRACK = "testing"
"""The track of `roverd run --sim` by default: a closed loop, so every mode (Autonomous too)
can be practised for as long as one likes; `--track training` is the thesis's open 5 m track,
driven to its end in about 50 s."""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `run`."""
    parser = sub.add_parser(
        "run",
        help="run the rover daemon (camera, remote, learning, driving)",
        description="Run the daemon until SIGTERM/SIGINT. --sim uses the simulated camera and "
        "motor link on --track (default: the testing loop); --state-dir and --port override "
        "the config file (--port 0 picks a free port; the log line event=listening says which, "
        "and `roverd token --state-dir DIR` prints its URL). In --sim, SIGUSR1 (`roverd "
        "put-back --state-dir DIR`) puts the rover back at the start of its track.",
    )
    parser.add_argument("--config", default=None,
                        help="configuration file (default: the shipped config.toml)")
    parser.add_argument("--sim", action="store_true", help="simulated camera and motor link")
    parser.add_argument(
        "--track", default=None, metavar="NAME|FILE",
        help=f"with --sim: a built-in track (training, testing, validation) or a track file "
        f"(default: {SIM_TRACK}, a loop)",
    )
    parser.add_argument("--state-dir", default=None, help="state directory (default: config)")
    parser.add_argument("--port", type=int, default=None, help="remote port (0: pick a free one)")
    parser.set_defaults(func=run_daemon)


PUT_BACK_SIGNAL = signal.SIGUSR1
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
"""The signals that stop the daemon: the first stops it cleanly, a second forces the exit (1)."""
"""The signal that puts the simulated rover back (`roverd put-back` sends it)."""


def effective_config(args: argparse.Namespace) -> RoverConfig:
    """The config file with the command-line overrides applied."""
    config = load_config(config_choice(args.config))
    updates: dict[str, Any] = {}
    if args.sim:
        updates["camera"] = config.camera.model_copy(update={"source": "sim"})
        updates["link"] = config.link.model_copy(update={"kind": "sim"})
    if args.port is not None:
        if not 0 <= args.port <= 65535:
            raise ConfigError(f"--port {args.port}: use 0..65535 (0 picks a free port)")
        updates["remote"] = config.remote.model_copy(update={"port": args.port})
    return config.model_copy(update=updates) if updates else config


def state_dir_of(args_dir: str | None, config: RoverConfig) -> Path:
    """--state-dir, else [state] dir, else $STATE_DIRECTORY or ~/.local/state/roverd."""
    if args_dir:
        return Path(args_dir).expanduser()
    if config.state.dir:
        return Path(config.state.dir).expanduser()
    return default_state_dir()


def run_command(args: argparse.Namespace, port: int | None = None) -> str:
    """This `roverd run` command line as given, with --port `port` instead when one is given."""
    parts = ["roverd", "run"]
    if args.config is not None:
        parts += ["--config", args.config]
    if args.sim:
        parts.append("--sim")
    if getattr(args, "track", None) is not None:
        parts += ["--track", args.track]
    if args.state_dir is not None:
        parts += ["--state-dir", args.state_dir]
    chosen = port if port is not None else args.port
    if chosen is not None:
        parts += ["--port", str(chosen)]
    return shlex.join(parts)


def port_in_use(host: str, port: int) -> bool:
    """Whether the phone server could not listen on host:port (another server holds it).

    It binds as the server will (address reuse on, each address of the host) and lets go at
    once: a port held by a listening socket is refused, one in TIME_WAIT is not."""
    if port == 0:
        return False
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror:
        return False  # the server reports an unknown host itself
    for family, kind, proto, _, address in dict.fromkeys(infos):
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                probe.bind(address)
            except OSError as error:
                if error.errno == errno.EADDRINUSE:
                    return True
    return False


def check_port(config: RoverConfig, args: argparse.Namespace, state_dir: Path) -> None:
    """ConfigError, with the command that works, when the phone server's port is taken."""
    if "web" not in config.remote.enabled:
        return
    host, port = config.remote.host, config.remote.port
    if not port_in_use(host, port):
        return
    from roverd.app.daemon.pairing import read_serving

    holder = read_serving(state_dir)
    who = (f"roverd (pid {holder.pid}) already runs with the state directory {state_dir}; "
           "stop it first, or" if holder is not None and holder.port == port else
           "another program listens there; stop it, or")
    raise ConfigError(
        f"port {port} on {host or 'every address'} is already in use: {who} pass another "
        f"port: `{run_command(args, port=0)}` picks a free one "
        f"(`{shlex.join(['roverd', 'token', '--state-dir', str(state_dir)])}` then prints its "
        "URL), or set [remote] port"
    )


def uses_sim(config: RoverConfig) -> bool:
    """Whether the camera or the motor link is the simulated one (--sim, or the config)."""
    return config.camera.source == "sim" or config.link.kind == "sim"


def sim_track(args: argparse.Namespace, config: RoverConfig) -> Track | None:
    """The track of the simulated rover (None without one); --track needs the simulator."""
    chosen: str | None = getattr(args, "track", None)
    if not uses_sim(config):
        if chosen is not None:
            raise ConfigError(f"--track {chosen}: only the simulated rover has a track; add --sim")
        return None
    from roverd.app.lab.rig import load_track
    from roverd.sim.track import BUILTIN_TRACKS

    name = SIM_TRACK if chosen is None else chosen
    try:
        return load_track(name)
    except TrackError as error:
        raise TrackError(
            f"--track {name}: {error}; give a built-in track ({', '.join(BUILTIN_TRACKS)}) "
            "or a track file"
        ) from None


def build_devices(
    config: RoverConfig, log: EventLog, track: Track | None = None
) -> tuple[Devices, SimBody | None]:
    """Camera and motor link as the config names them (remotes are added by the caller), and
    the simulated chassis on `track` when one is simulated."""
    sim_camera = sim_link = body = None
    if uses_sim(config):
        from roverd.ports import LoopClock
        from roverd.sim.devices import sim_devices

        # the loop's clock: the one the daemon's timeouts follow (virtual under a virtual loop)
        sim_camera, sim_link, body = sim_devices(config.sim, LoopClock(), config.camera.fps, track)
    if config.camera.source == "sim":
        camera: Any = sim_camera
    else:
        from roverd.adapters.camera import camera_from_config

        camera = camera_from_config(config.camera, log)
    if config.link.kind == "sim":
        link: Any = sim_link
    elif config.link.kind == "serial":
        from roverd.adapters.serial_link import SerialMotorLink

        link = SerialMotorLink(config.link)
    else:
        from roverd.adapters.ble_link import BleMotorLink

        link = BleMotorLink(config.link)
    where = {} if track is None else {"track": track.name, "closed": track.closed}
    log("devices", camera=config.camera.source, backend=config.camera.backend, link=config.link.kind, **where)
    return Devices(camera=camera, link=link), body


OFF_LOOP_THREADS = 2


def stop_signals_at_start() -> list[str]:
    """Until the loop's own handlers take over, a stop signal is noted (the daemon then stops
    as soon as it runs: nothing drives before that) instead of killing the process by the
    signal; a second one exits 1 at once. The list the names are noted in."""
    noted: list[str] = []

    def note(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if noted:
            with contextlib.suppress(OSError):
                os.write(sys.stderr.fileno(), f"roverd: second {name} while starting: exit\n".encode())
            os._exit(1)
        noted.append(name)

    for sig in STOP_SIGNALS:
        signal.signal(sig, note)
    return noted


def run_daemon(args: argparse.Namespace) -> int:
    """Build everything from the config and serve until a signal."""
    stopped_at_start = stop_signals_at_start()
    if os.environ.get("ROVERD_MALLOC", "") != "default":  # "default": glibc's own, to compare
        tune_malloc()
    config = effective_config(args)
    state_dir = state_dir_of(args.state_dir, config)
    track = sim_track(args, config)
    check_port(config, args, state_dir)  # before anything starts: no `ready`, then a crash
    log = EventLog(level=config.runtime.log_level)
    route_logging(log)
    log("starting", state_dir=str(state_dir), config=config_name(args.config), pid=os.getpid())
    store = StateStore(state_dir, log)
    # One daemon per state directory, held until exit; `roverd cases|road|lineage` refuse then.
    lock = StateLock(state_dir)
    lock.acquire("stop it first, or start this one with another --state-dir DIR")
    devices, body = build_devices(config, log, track)
    store.prepare()
    from roverd.app.daemon.pairing import (
        TokenFile,
        clear_serving,
        pairing_url,
        redact_url,
        remotes_from_config,
        show_pairing,
        token_path,
        write_serving,
    )

    # read again at each request: `roverd token --rotate` takes effect without a restart
    current_token = TokenFile(state_dir)
    if "ble" in config.remote.enabled:
        from roverd.app.state.paired_boxes import PairedBoxes

        devices.boxes = PairedBoxes(state_dir, config.remote.ble_address)
    remotes = remotes_from_config(config.remote, current_token, boxes=devices.boxes)
    devices.remotes = remotes
    if remotes:
        from roverd.adapters.web_remote import encode_jpeg

        devices.encode_video = encode_jpeg

    async def announce() -> None:
        for remote in remotes:
            ready = getattr(remote, "ready", None)
            if isinstance(ready, asyncio.Event):
                await ready.wait()
                port = getattr(remote, "port", config.remote.port)
                url = pairing_url(config.remote.host, int(port), current_token())
                # `roverd token` reads where this daemon listens from its state directory
                write_serving(state_dir, config.remote.host, int(port), sim=body is not None)
                # The log goes to the journal: the token stays in its 0600 file.
                log("listening", kind=type(remote).__name__, host=config.remote.host, port=port,
                    url=redact_url(url), token_file=str(token_path(state_dir)),
                    pair=shlex.join(["roverd", "token", "--state-dir", str(state_dir)]))
                if sys.stderr.isatty():  # the person at the terminal gets the URL and its QR code
                    show_pairing(url, sys.stderr, qr=True)

    def put_back(by: str) -> None:
        """The person's hand puts the simulated rover back at the start of its track (SIGUSR1
        from `roverd put-back`, or the page's button in --sim)."""
        if body is None:
            log("put_back_refused", level="warning", by=by, reason="not simulated: carry the rover back")
            return
        pose = body.put_back()
        runtime.rover_placed()  # as after any placement: no memory of the last command
        log("put_back", by=by, track=track.name if track else "", x=round(pose.x, 3),
            y=round(pose.y, 3), heading_deg=round(math.degrees(pose.heading), 1),
            mode=runtime.machine.mode.value)

    if body is not None:
        for remote in remotes:
            actions = getattr(remote, "actions", None)
            if isinstance(actions, dict):  # the phone page: its "Put the rover back" button
                actions["put-back"] = functools.partial(put_back, "page")

    def force() -> None:
        log.close(1.0)
        sys.stdout.flush()
        os._exit(1)

    def forced_after_the_stop(signum: int, _frame: object) -> None:
        """A second signal once the runtime has stopped (the motors were stopped on its way
        out): exit 1 soon. The log's lock may be held by the code this interrupted, so the
        writer thread is given up to a second, without the lock, to write the lines already
        queued (the motors' stop among them), and this line goes straight to stdout after them."""
        name = signal.Signals(signum).name
        log.drain_without_locks(1.0)
        line = format_event("shutdown_forced", {"level": "error", "reason": f"second {name} after the stop"})
        with contextlib.suppress(OSError):
            os.write(sys.stdout.fileno(), (line + "\n").encode())
        os._exit(1)

    runtime = Runtime(
        config,
        devices,
        store,
        log=log,
        notifier=Notifier.from_environment(),
        on_force=force,
        side_tasks=[announce],
    )
    runtime.restore()

    async def main() -> int:
        loop = asyncio.get_running_loop()
        # The daemon's off-loop work (histograms, decisions, saves) needs two threads, not
        # the default min(32, cores + 4): every thread that allocates keeps its own arena.
        loop.set_default_executor(ThreadPoolExecutor(OFF_LOOP_THREADS, thread_name_prefix="roverd-off-loop"))
        signals = {"count": 0}

        def on_signal(name: str) -> None:
            signals["count"] += 1
            if signals["count"] > 1:
                log("shutdown_forced", level="error", reason=f"second {name}")
                runtime.emergency(f"second {name}")
                force()
            runtime.request_stop(name)

        for sig in STOP_SIGNALS:
            loop.add_signal_handler(sig, on_signal, sig.name)
        loop.add_signal_handler(PUT_BACK_SIGNAL, put_back, "signal")
        if stopped_at_start:  # a stop signal came while starting: stop now, by the same path
            on_signal(stopped_at_start[0])
        try:
            return await runtime.run()
        finally:
            # The loop's handlers go with the loop (back to the default: killed by the
            # signal); from here to the exit a stop signal is a second one all the same.
            for sig in STOP_SIGNALS:
                loop.remove_signal_handler(sig)
                signal.signal(sig, forced_after_the_stop)

    try:
        return asyncio.run(main())
    except ExceptionGroup as group:
        # The runtime stopped the motors and logged each error (event=crashed); say it plainly.
        for error in group.exceptions:
            print(f"roverd: error: {type(error).__name__}: {error}", file=sys.stderr)
        return 1
    finally:
        clear_serving(state_dir)  # this daemon no longer serves; `roverd token` says so
        log.close()  # every line the loop handed to the log's writer, `stopped` last
        # The interpreter's own teardown puts its handlers back to the default (killed by
        # the signal, exit -15) before it ends: from here a stop signal is ignored, and the
        # process exits with its code a moment later.
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
