"""A `roverd run` subprocess for the benchmarks and the tests: started on a state directory,
addressed, pinged, sampled (RSS, log lines), its log read and stopped."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from roverd.app.logs import parse_line
from roverd.errors import RoverError


def start_daemon(state: Path, *args: str) -> tuple[subprocess.Popen[str], str]:
    """`roverd run --state-dir STATE --port 0 ARGS...` as a subprocess, once it listens:
    the process (stdout piped, logfmt) and its pairing URL (the log names the port; the
    token is read from the state directory, since the log never carries it)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("NOTIFY_SOCKET", None)
    command = [sys.executable, "-m", "roverd.app.cli", "run", "--state-dir", str(state), "--port", "0"]
    process = subprocess.Popen(
        [*command, *args], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env
    )
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("event=listening"):
            return process, listening_url(parse_line(line), state)
    process.kill()
    process.wait()
    raise RoverError(f"roverd run {' '.join(args)}: the daemon exited before it listened")


def listening_url(fields: dict[str, str], state: Path) -> str:
    """The loopback pairing URL of a daemon's `listening` line, with the token of `state`."""
    from roverd.app.daemon.pairing import pairing_url, read_token

    token = read_token(state)
    if token is None:
        raise RoverError(f"{state}: no pairing token (remote_token) although the daemon listens")
    return pairing_url("127.0.0.1", int(fields["port"]), token)


def socket_uri(url: str) -> str:
    """The websocket address of a pairing URL (token included)."""
    port = url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1]
    token = url.split("token=", 1)[1]
    return f"ws://127.0.0.1:{port}/ws?token={token}"


def rss_mb(pid: int) -> float:
    """Resident set size of a process in MB (Linux /proc), 0 when it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _cmdline(pid: int) -> bytes:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as handle:
            return handle.read()
    except OSError:
        return b""


def children(pid: int) -> list[int]:
    """Child processes of every thread of `pid` (a pool spawned from a thread is its child),
    but a child forked and not yet exec'd: it has its parent's command line and shares all of
    its parent's pages, so its RSS, counted too, would double the parent's for an instant."""
    found: list[int] = []
    try:
        threads = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return found
    for tid in threads:
        try:
            with open(f"/proc/{pid}/task/{tid}/children", encoding="ascii") as handle:
                found.extend(int(p) for p in handle.read().split())
        except OSError:
            continue
    own = _cmdline(pid)
    return [child for child in found if _cmdline(child) != own]


def stopped_lines(process: subprocess.Popen[str]) -> list[str]:
    """SIGTERM to a daemon of `start_daemon`; the log lines it wrote from then to its end."""
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=30)
    return out.splitlines()


def events_of(lines: list[str], name: str) -> list[dict[str, str]]:
    """The parsed fields of the log lines of event `name`."""
    return [parse_line(x) for x in lines if x.startswith(f"event={name}")]


def ended(process: subprocess.Popen[str]) -> None:
    """Kill a daemon that is still running (a benchmark that failed half way)."""
    if process.poll() is None:
        process.kill()
        process.wait()


class Pinger:
    """A page in a thread of its own, with its own event loop (so a flooding client's busy
    loop in the caller does not delay it), pinging every `period_s` and keeping
    (sent at, round trip) for every pong, on the monotonic clock."""

    def __init__(self, url: str, period_s: float = 0.05) -> None:
        self.url = url
        self.period_s = period_s
        self.rtts: list[tuple[float, float]] = []
        self._sent: dict[int, float] = {}
        self._done = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End the pinging and close its socket."""
        self._done.set()
        self._thread.join(10)

    def worst(self, start: float, end: float) -> float:
        """The longest round trip of the pings sent in [start, end), in seconds (0: none)."""
        return max((rtt for sent, rtt in self.rtts if start <= sent < end), default=0.0)

    async def _run(self) -> None:
        from websockets.asyncio.client import connect

        async with connect(socket_uri(self.url), max_queue=None) as ws:
            reader = asyncio.create_task(self._read(ws))
            try:
                ping = 0
                while not self._done.is_set():
                    ping += 1
                    self._sent[ping] = time.monotonic()
                    await ws.send(json.dumps({"v": 1, "type": "ping", "id": ping}))
                    await asyncio.sleep(self.period_s)
            finally:
                reader.cancel()

    async def _read(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            async for message in ws:
                if isinstance(message, str) and '"pong"' in message:
                    sent = self._sent.pop(int(json.loads(message)["id"]), None)
                    if sent is not None:
                        self.rtts.append((sent, time.monotonic() - sent))
        except ConnectionClosed:
            return


class Sampler:
    """RSS of a daemon and its worker processes, sampled together (MB), and its log lines,
    read as they come (a full pipe would block the daemon's log writer)."""

    def __init__(self, process: subprocess.Popen[str]) -> None:
        import threading

        self.process = process
        self.lines: list[str] = []
        self.main = self.worker = self.total = 0.0
        self.last_total = 0.0
        assert process.stdout is not None
        stdout = process.stdout
        self._reader = threading.Thread(target=lambda: self.lines.extend(stdout), daemon=True)
        self._reader.start()

    def sample(self) -> float:
        main = rss_mb(self.process.pid)
        worker = sum(rss_mb(p) for p in children(self.process.pid))
        self.main, self.worker = max(self.main, main), max(self.worker, worker)
        self.total = max(self.total, main + worker)
        self.last_total = main + worker
        return main + worker

    def events(self, name: str) -> list[dict[str, str]]:
        return [parse_line(x) for x in list(self.lines) if x.startswith(f"event={name} ")]

    def stop(self) -> int:
        self.process.send_signal(signal.SIGTERM)
        try:
            code = self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait()
        self._reader.join(timeout=5)
        return code


async def sample_for(sampler: Sampler, seconds: float, every_s: float = 0.2) -> None:
    """Sample `sampler` every `every_s` for `seconds`."""
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    while loop.time() < end:
        sampler.sample()
        await asyncio.sleep(every_s)


async def drain_replies(ws: Any) -> None:
    """Read and drop whatever the daemon sends on `ws` (its status, video, replies)."""
    async for _ in ws:
        pass


def state_writes(lines: list[str], scale: float, prefix: str, per: str) -> dict[str, float]:
    """What `lines` (a daemon's log) say was written, times `scale`: the log's own bytes and
    every state file's saves (`state_saved`: whole files, appends and compactions alike), in
    all and by file, as `{prefix}log_bytes{per}`, `{prefix}state_bytes{per}_{file}`..."""
    saved = [parse_line(x) for x in lines if x.startswith("event=state_saved ")]
    result = {
        # each line keeps its newline
        f"{prefix}log_bytes{per}": float(round(sum(len(x) for x in lines) * scale)),
        f"{prefix}state_bytes{per}": float(round(sum(int(f["bytes"]) for f in saved) * scale)),
        f"{prefix}state_saves{per}": round(len(saved) * scale, 1),
    }
    for file in sorted({f["file"] for f in saved}):
        written = sum(int(f["bytes"]) for f in saved if f["file"] == file)
        result[f"{prefix}state_bytes{per}_{file}"] = float(round(written * scale))
        result[f"{prefix}state_saves{per}_{file}"] = round(sum(f["file"] == file for f in saved) * scale, 1)
    return result
