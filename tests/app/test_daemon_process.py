"""`roverd run --sim` as a process (SIGTERM exits 0, stops last, logs no token); the service unit verifies."""

from __future__ import annotations

import http.client
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from waiting import PATIENCE

from roverd.app.cli.command import main
from roverd.app.daemon.pairing import REDACTED, read_token, serving_path, token_path, write_serving
from roverd.app.logs import parse_line

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "roverd.service"


# Six Python processes start in this test (the daemon, token, cases, a second run, put-back),
# each importing numpy and OpenCV: seconds apiece on a loaded machine.
@pytest.mark.timeout(45 * PATIENCE)
def test_sigterm_stops_motors_last_and_exits_zero(tmp_path: Path) -> None:
    # this tree's roverd, whatever the virtualenv has installed (the process runs in tmp_path)
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
    env.pop("NOTIFY_SOCKET", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "roverd.app.cli", "run", "--sim", "--state-dir", str(tmp_path), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    lines: list[str] = []
    try:
        assert process.stdout is not None
        deadline = time.monotonic() + 15 * PATIENCE
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip("\n"))
            if line.startswith("event=listening"):
                break
        listening = [parse_line(x) for x in lines if x.startswith("event=listening")]
        assert listening, "\n".join(lines) + (process.stderr.read() if process.stderr else "")
        port = int(listening[0]["port"])
        assert port > 0  # --port 0 picked a free port and said which
        # `roverd token` with the same --state-dir prints the URL this daemon serves
        token_out = subprocess.run(
            [sys.executable, "-m", "roverd.app.cli", "token", "--no-qr", "--state-dir", str(tmp_path)],
            capture_output=True, text=True, env=env, cwd=tmp_path, timeout=30,
        )
        assert token_out.returncode == 0, token_out.stderr
        assert f":{port}/?token={read_token(tmp_path)}" in token_out.stdout
        assert f"pid {process.pid}" in token_out.stderr
        # while it runs, the teaching-data commands and a second daemon on its state directory
        # are refused, naming it (it holds roverd.lock)
        for argv in (["cases", "undo", "1"], ["run", "--sim", "--port", "0"]):
            refused = subprocess.run(
                [sys.executable, "-m", "roverd.app.cli", *argv, "--state-dir", str(tmp_path)],
                capture_output=True, text=True, env=env, cwd=tmp_path, timeout=30,
            )
            assert refused.returncode == 2, (argv, refused.stderr)
            assert f"roverd (pid {process.pid}) is running with this state directory" in refused.stderr
        # the simulated rover drives the testing loop by default, and can be put back
        devices = [parse_line(x) for x in lines if x.startswith("event=devices")]
        assert devices[0]["track"] == "testing" and devices[0]["closed"] == "true"
        put_back = subprocess.run(
            [sys.executable, "-m", "roverd.app.cli", "put-back", "--state-dir", str(tmp_path)],
            capture_output=True, text=True, env=env, cwd=tmp_path, timeout=30,
        )
        assert put_back.returncode == 0, put_back.stderr
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip("\n"))
            if line.startswith("event=put_back"):
                break
        placed = [parse_line(x) for x in lines if x.startswith("event=put_back")]
        assert placed and placed[0]["track"] == "testing", "\n".join(lines)
        assert placed[0]["by"] == "signal"
        # the page's button: POST /action/put-back with the token, from the page's origin
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("POST", "/action/put-back", headers={
            "Cookie": f"roverd_token={read_token(tmp_path)}", "Origin": f"http://127.0.0.1:{port}"})
        assert conn.getresponse().status == 204
        conn.close()
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip("\n"))
            if line.startswith("event=put_back"):
                break
        assert parse_line(lines[-1]).get("by") == "page", "\n".join(lines)
        process.send_signal(signal.SIGTERM)
        out, err = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
    lines += out.splitlines()
    assert process.returncode == 0, err
    # The journal gets stdout and stderr: neither carries the pairing token (its file does).
    token = read_token(tmp_path)
    assert token is not None and token not in "\n".join(lines) + err
    assert listening[0]["url"].endswith(f"?token={REDACTED}")
    assert listening[0]["token_file"] == str(token_path(tmp_path))
    events = [parse_line(x) for x in lines if x.startswith("event=")]
    motor = [e for e in events if e["event"] == "motor"]
    assert motor and motor[-1]["action"] == "stop"
    names = [e["event"] for e in events]
    assert names[0] == "starting" and names.index("starting") < names.index("state_restored")
    assert names.index("shutdown_requested") < names.index("stopped")
    assert events[-1]["event"] == "stopped" and events[-1]["code"] == "0"
    assert not serving_path(tmp_path).exists()  # a stopped daemon serves nothing


def test_a_port_in_use_is_a_clear_error_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as holder:
        holder.bind(("0.0.0.0", 0))
        holder.listen()
        port = holder.getsockname()[1]
        code = main(["run", "--sim", "--state-dir", str(tmp_path), "--port", str(port)])
    out, err = capsys.readouterr()
    assert code == 2
    assert f"port {port} on 0.0.0.0 is already in use" in err
    # the fix is a command that works: the same command with --port 0
    assert f"`roverd run --sim --state-dir {tmp_path} --port 0` picks a free one" in err
    assert "event=ready" not in out and "Errno" not in err
    assert not token_path(tmp_path).exists()  # nothing was started


def test_track_and_put_back_say_what_works(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    state = ["--state-dir", str(tmp_path)]
    real = tmp_path / "real.toml"  # the shipped config is simulated; this one is the robot's
    real.write_text('[camera]\nsource = "0"\n[link]\nkind = "serial"\n')
    assert main(["run", "--config", str(real), "--track", "testing", *state]) == 2
    assert "only the simulated rover has a track; add --sim" in capsys.readouterr().err
    assert main(["run", "--sim", "--track", "nowhere", *state]) == 2
    err = capsys.readouterr().err
    assert "--track nowhere" in err and "training, testing, validation" in err
    assert main(["put-back", *state]) == 2  # no daemon runs with this state directory
    assert f"`roverd run --sim --state-dir {tmp_path}`" in capsys.readouterr().err
    write_serving(tmp_path, "127.0.0.1", 8080, sim=False)  # a daemon on the real rover
    assert main(["put-back", *state]) == 2
    assert "carry it back by hand" in capsys.readouterr().err
    assert not token_path(tmp_path).exists()  # nothing was started


def test_service_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        if os.environ.get("CI") == "true":
            pytest.fail("systemd-analyze missing: run scripts/install-system-deps (package systemd)")
        pytest.skip("systemd-analyze not installed (package systemd)")
    text = UNIT.read_text()
    for needed in (
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "StateDirectory=roverd",
        "ProtectSystem=strict",
        "NoNewPrivileges=yes",
        "PrivateTmp=yes",
        "SupplementaryGroups=dialout video bluetooth",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6",
    ):
        assert needed in text
    # verify insists that ExecStart exists: point it at this checkout's entry point.
    entry = Path(sys.executable).with_name("roverd")
    assert entry.exists()
    unit = tmp_path / "roverd.service"
    unit.write_text(text.replace("/opt/roverd/venv/bin/roverd", str(entry)))
    result = subprocess.run(
        [tool, "verify", str(unit)], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    complaints = (result.stdout + result.stderr).strip()
    assert result.returncode == 0 and not complaints, complaints


def start_sim(state: Path, until: str = "event=listening") -> subprocess.Popen[str]:
    """`roverd run --sim` from this tree, once it printed a line that starts with `until`."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
    env.pop("NOTIFY_SOCKET", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "roverd.app.cli", "run", "--sim", "--state-dir", str(state), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=state,
    )
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith(until):
            return process
    process.kill()
    process.wait()
    raise AssertionError("the daemon exited before it listened")


@pytest.mark.timeout(30 * PATIENCE)
def test_a_sigterm_while_starting_stops_the_daemon_cleanly_once_it_runs(tmp_path: Path) -> None:
    # `starting` comes before the devices are built (the simulated world takes seconds): the
    # signal falls in the start-up, before the loop's own handlers exist
    process = start_sim(tmp_path, until="event=starting")
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=20 * PATIENCE)
    lines = [parse_line(x) for x in out.splitlines() if x.startswith("event=")]
    assert process.returncode == 0, (process.returncode, out[-2000:])  # not -15: killed by it
    requested = [f for f in lines if f["event"] == "shutdown_requested"]
    assert [f["reason"] for f in requested] == ["SIGTERM"], out[-2000:]
    assert any(f["event"] == "motor" and f.get("action") == "stop" for f in lines), out[-2000:]
    assert lines[-1]["event"] == "stopped" and lines[-1]["reason"] == "SIGTERM" and lines[-1]["code"] == "0"


@pytest.mark.timeout(30 * PATIENCE)
@pytest.mark.parametrize("gap_s", [0.0, 0.05, 0.15])
def test_a_second_sigterm_never_kills_the_daemon_by_the_signal(tmp_path: Path, gap_s: float) -> None:
    process = start_sim(tmp_path)
    process.send_signal(signal.SIGTERM)
    time.sleep(gap_s)
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=20 * PATIENCE)
    lines = [parse_line(x) for x in out.splitlines() if x.startswith("event=")]
    # the signals may arrive as one; a second one forces (1) or finds the stop done (0)
    assert process.returncode in (0, 1), (process.returncode, out[-2000:])
    stops = [f for f in lines if f["event"] == "motor" and f.get("action") in ("stop", "estop")]
    assert stops, out[-2000:]  # motors stopped either way (out-of-band when forced)
    if process.returncode == 1:
        assert any(f["event"] == "shutdown_forced" for f in lines), out[-2000:]
