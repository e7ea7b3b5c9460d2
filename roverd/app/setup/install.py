"""`roverd install`: the rover set up as a systemd service by one idempotent command, and undone.

Only the standard library is imported here, so the OS's python3 runs it from a fresh clone
before any venv exists (`sudo python3 -m roverd.app.setup.install`); once installed the same code
is `roverd install`. Every check reads files under the root (`/etc/passwd`, `/etc/group`,
dpkg's status, the venv, `/etc`), so `--root DIR` runs the whole install into DIR: the files
are written there and every command is printed, none is run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from roverd.app.setup.install_host import (
    ARDUINO_LINK,
    NO_CAMERA,
    CameraChoice,
    InstallError,
    detect_camera,
    device_config,
    group_members,
    installed_packages,
    installed_unit,
    packages_of,
    sha256,
    sysfs_value,
    udev_rule,
    usb_id,
    users,
)
from roverd.errors import RoverError

CHECKOUT = Path(__file__).resolve().parents[3]
SERVICE = "roverd"
USER = "roverd"
GROUPS = ("dialout", "video", "bluetooth")
"""The serial port, the camera, and BlueZ over D-Bus (Debian's policy lets this group in)."""
STATE_DIR = "/var/lib/roverd"
CONFIG_FILE = "/etc/roverd/config.toml"
MANIFEST_FILE = "/etc/roverd/installed.json"
UNIT_FILE = "/etc/systemd/system/roverd.service"
WANTS_LINK = "/etc/systemd/system/multi-user.target.wants/roverd.service"
UDEV_RULE_FILE = "/etc/udev/rules.d/99-roverd-arduino.rules"
DPKG_STATUS = "/var/lib/dpkg/status"
ARDUINO_IDS = ("2341:0043", "2341:0001", "2341:0243", "2a03:0043", "1a86:7523")
"""USB vendor:product of an Uno R3, the first Uno, the Genuino Uno, arduino.org's Uno and the
CH340 of the common clones (any other USB serial adapter with a CH340 gets the name too:
pass --usb-id to name only the board's)."""
LISTEN_WAIT_S = 30.0



class Runner(Protocol):
    """Runs one command; a failure raises InstallError unless `check` is False."""

    def __call__(self, command: Sequence[str], *, check: bool = True) -> int: ...


def run_command(command: Sequence[str], *, check: bool = True) -> int:
    """The real runner: the command with this terminal's output."""
    try:
        code = subprocess.run(list(command), check=False).returncode
    except FileNotFoundError:
        raise InstallError(f"`{shlex.join(command)}`: {command[0]} is not installed") from None
    if code != 0 and check:
        raise InstallError(f"`{shlex.join(command)}` failed (exit {code}); fix what it said and run "
                           "roverd install again (what is done already is kept)")
    return code


@dataclass
class Printed:
    """The --root runner: every command is printed and kept, none is run."""

    say: Callable[[str], None]
    commands: list[list[str]] = field(default_factory=list)

    def __call__(self, command: Sequence[str], *, check: bool = True) -> int:
        self.commands.append(list(command))
        self.say(f"would run  {shlex.join(command)}")
        return 0


# ------------------------------------------------------------------------- the installer


@dataclass
class Installer:
    """One install or uninstall into `root`; `run` runs (or, under --root, prints) commands."""

    root: Path
    run: Runner
    say: Callable[[str], None] = print
    checkout: Path = CHECKOUT
    venv: Path | None = None
    camera: str = "auto"
    usb_ids: Sequence[str] = ARDUINO_IDS
    listen_wait_s: float = LISTEN_WAIT_S
    changes: int = 0

    def __post_init__(self) -> None:
        self.venv = self.venv or self.checkout / "venv"
        needed = ("pyproject.toml", "config.toml", "systemd/roverd.service", "scripts/install-system-deps")
        absent = [name for name in needed if not (self.checkout / name).is_file()]
        if absent:
            raise InstallError(f"{self.checkout} is not a roverd checkout (no {', '.join(absent)}): run "
                               "it from a clone, `cd /opt/roverd && sudo python3 -m "
                               "roverd.app.setup.install`")
        for what, path in (("checkout", self.checkout), ("venv", self.venv)):
            if path.is_relative_to("/home") or path.is_relative_to("/root"):
                raise InstallError(f"{what} {path}: the unit's ProtectHome=yes hides /home and /root "
                                   "from the daemon; clone roverd to /opt/roverd and install from there")
            real = path.resolve()
            if real.is_relative_to("/tmp") or real.is_relative_to("/var/tmp"):
                raise InstallError(f"{what} {path}: the unit's PrivateTmp=yes gives the daemon an empty "
                                   "/tmp and /var/tmp of its own, where it would not find it; clone roverd "
                                   "to /opt/roverd and install from there")

    def at(self, path: str | Path) -> Path:
        """A system path inside the root."""
        return self.root / str(path).lstrip("/")

    def _ok(self, what: str) -> None:
        self.say(f"ok         {what}")

    def changed(self, what: str) -> None:
        """A change made (a file written or removed)."""
        self.changes += 1
        self.say(f"changed    {what}")

    @property
    def trial(self) -> bool:
        """Under --root: files are written into the root, commands only printed."""
        return isinstance(self.run, Printed)

    def ran(self, done: str, would: str) -> None:
        """A change made by commands: `done` when they ran, `would ...` when only printed."""
        if self.trial:
            self.changes += 1
            self.say(f"would      {would}")
        else:
            self.changed(done)

    def _write(self, path: str, content: str, manifest: dict[str, Any], mode: int = 0o644) -> bool:
        """Write `content` to `path` unless it holds it already; True when it was written."""
        target = self.at(path)
        data = content.encode()
        manifest["files"][path] = sha256(data)
        if target.is_file() and target.read_bytes() == data:
            return False
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
        target.chmod(mode)
        return True

    def read_manifest(self) -> dict[str, Any]:
        """What roverd install added, as `MANIFEST_FILE` lists it (empty when it has not run)."""
        path = self.at(MANIFEST_FILE)
        if path.is_file():
            try:
                data: dict[str, Any] = json.loads(path.read_text())
                data.setdefault("files", {})
                return data
            except ValueError as error:
                raise InstallError(f"{path}: not JSON ({error}); it lists what roverd install "
                                   "added: fix it or delete it (then --uninstall removes nothing)") from None
        return {"version": 1, "files": {}, "created_user": False, "added_groups": [], "created_venv": False}

    # ------------------------------------------------------------------ install

    def install(self) -> int:
        """Every step, each done only when it is not done yet. The exit status (0)."""
        assert self.venv is not None
        manifest = self.read_manifest()
        manifest.update(checkout=str(self.checkout), venv=str(self.venv))
        camera = detect_camera(self.root, self.camera, trial=self.trial)
        if camera is NO_CAMERA:
            self.say(f"WARN       no camera found under {self.root}: the config names the first "
                     "camera; on the rover connect it, or pass --camera picamera2 or --camera usb")
        script = self.checkout / "scripts" / "install-system-deps"
        groups = ["rover"] + (["picamera2"] if camera.backend == "picamera2" else [])
        wanted = [p for group in groups for p in packages_of(group, script)]
        missing = sorted(set(wanted) - installed_packages(self.at(DPKG_STATUS)))
        if missing:
            self.run(["bash", str(script), *groups])
            self.ran(f"packages {' '.join(missing)} installed", f"install packages {' '.join(missing)}")
        else:
            self._ok(f"packages {' '.join(wanted)}")

        if USER not in users(self.at("/etc/passwd")):
            self.run(["useradd", "--system", "--user-group", "--home-dir", STATE_DIR, "--no-create-home",
                      "--shell", "/usr/sbin/nologin", USER])
            manifest["created_user"] = True
            self.ran(f"user {USER} created", f"create user {USER}")
        members = group_members(self.at("/etc/group"))
        lacking = [g for g in GROUPS if USER not in members.get(g, set())]
        if lacking:
            self.run(["usermod", "--append", "--groups", ",".join(lacking), USER])
            manifest["added_groups"] = sorted(set(manifest["added_groups"]) | set(lacking))
            listed = ", ".join(lacking)
            self.ran(f"user {USER} added to {listed}", f"add user {USER} to {listed}")
        else:
            self._ok(f"user {USER} in {', '.join(GROUPS)}")

        self._venv(camera, manifest)

        config = self.at(CONFIG_FILE)
        if config.is_file():
            self._ok(f"{CONFIG_FILE} kept as it is{self._simulated(config)}")
        else:
            text = device_config((self.checkout / "config.toml").read_text(), camera)
            self._write(CONFIG_FILE, text, manifest)
            self.changed(f"{CONFIG_FILE} written: camera {camera.backend} {camera.source} ({camera.why}), "
                          f"link serial {ARDUINO_LINK}")
        restart = self._udev(manifest)
        restart = self._unit(manifest) or restart

        enabled = self.at(WANTS_LINK).is_symlink() or self.at(WANTS_LINK).exists()
        if not enabled:
            self.run(["systemctl", "enable", "--now", SERVICE])
            self.ran(f"{SERVICE}.service enabled and started", f"enable and start {SERVICE}.service")
        elif restart or self.changes:
            self.run(["systemctl", "try-restart", SERVICE])
            if self.trial:
                self.say(f"would      restart {SERVICE}.service if it runs (it changed)")
            else:
                self._ok(f"{SERVICE}.service enabled (restarted if running: it changed)")
        else:
            self._ok(f"{SERVICE}.service enabled")
        self._write_manifest(manifest)
        self._pairing()
        self.done("changes")
        return 0

    def done(self, what: str) -> None:
        """The last line: how many `what` were made (or, under --root, would be)."""
        if self.trial:
            self.say(f"tried: {self.changes} {what} (the files written under {self.root}, the rest only "
                     "printed: `would ...`)")
        elif what == "changes" and not self.changes:
            self.say("nothing changed")
        else:
            self.say(f"done: {self.changes} {what}")

    def _simulated(self, config: Path) -> str:
        import tomllib

        try:
            data = tomllib.loads(config.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise InstallError(f"{config}: not valid TOML ({error}); fix it, or move it away and run "
                               "roverd install again to get a new one") from None
        sim = [f"[{s}] {k}" for s, k in (("camera", "source"), ("link", "kind"))
               if data.get(s, {}).get(k, "sim") == "sim"]
        return f" (WARN: {' and '.join(sim)} still select the simulator: set the real devices)" if sim else ""

    def _venv(self, camera: CameraChoice, manifest: dict[str, Any]) -> None:
        assert self.venv is not None
        system_site = camera.backend == "picamera2"  # Picamera2 comes from the OS, not a wheel
        cfg = self.at(self.venv / "pyvenv.cfg")
        flag = f"include-system-site-packages = {'true' if system_site else 'false'}"
        if not cfg.is_file():
            self.run(["python3", "-m", "venv", *(["--system-site-packages"] if system_site else []),
                      str(self.venv)])
            manifest["created_venv"] = True
            site = " with the system site packages" if system_site else ""
            self.ran(f"venv {self.venv} created{site}", f"create the venv {self.venv}{site}")
        elif flag not in cfg.read_text().splitlines():
            text = re.sub(r"^include-system-site-packages = \w+$", flag, cfg.read_text(), flags=re.M)
            cfg.write_text(text)
            self.changed(f"venv {self.venv}: {flag}")
        stamp = self.at(self.venv / ".roverd-installed")
        want = f"{self.checkout} {sha256((self.checkout / 'pyproject.toml').read_bytes())}\n"
        python = str(self.venv / "bin" / "python")
        if stamp.is_file() and stamp.read_text() == want:
            self._ok(f"roverd installed in {self.venv} from {self.checkout}")
            return
        self.run([python, "-m", "pip", "install", "--quiet", "--editable", str(self.checkout)])
        # the service cannot write bytecode (ProtectSystem=strict): compile it once here
        self.run([python, "-m", "compileall", "-q", str(self.checkout / "roverd")])
        if camera.backend == "picamera2" and self.run([python, "-c", "import picamera2"], check=False):
            self.say(f"WARN       {python} cannot import picamera2: the venv's numpy may be newer than "
                     f"the one the OS built it against; `{self.venv}/bin/pip install 'numpy<2'`")
        if not self.trial:
            stamp.write_text(want)
        self.ran(f"roverd installed in {self.venv} from {self.checkout} (editable)",
                  f"install roverd in {self.venv} from {self.checkout} (editable)")

    def _udev(self, manifest: dict[str, Any]) -> bool:
        if not self._write(UDEV_RULE_FILE, udev_rule(self.usb_ids), manifest):
            self._ok(f"{UDEV_RULE_FILE}: the Arduino ({', '.join(self.usb_ids)}) is {ARDUINO_LINK}")
            return False
        self.run(["udevadm", "control", "--reload"])
        self.run(["udevadm", "trigger", "--subsystem-match=tty", "--action=add"])
        plugged = self._arduino_plugged()
        self.changed(f"{UDEV_RULE_FILE} written: the Arduino ({', '.join(self.usb_ids)}) is "
                      f"{ARDUINO_LINK}{'' if plugged else ' once it is plugged in'}")
        return True

    def _arduino_plugged(self) -> bool:
        for device in self.at("/sys/bus/usb/devices").glob("*"):
            if f"{sysfs_value(device / 'idVendor')}:{sysfs_value(device / 'idProduct')}" in self.usb_ids:
                return True
        return False

    def _unit(self, manifest: dict[str, Any]) -> bool:
        assert self.venv is not None
        text = installed_unit((self.checkout / "systemd" / "roverd.service").read_text(), self.checkout,
                              self.venv)
        if not self._write(UNIT_FILE, text, manifest):
            self._ok(f"{UNIT_FILE} (ExecStart {self.venv}/bin/roverd)")
            return False
        self.run(["systemctl", "daemon-reload"])
        self.changed(f"{UNIT_FILE} written (ExecStart {self.venv}/bin/roverd)")
        return True

    def _write_manifest(self, manifest: dict[str, Any]) -> None:
        path = self.at(MANIFEST_FILE)
        manifest["files"].pop(MANIFEST_FILE, None)
        text = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
        if not path.is_file() or path.read_text() != text:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)

    def _pairing(self) -> None:
        assert self.venv is not None
        token = ["runuser", "-u", USER, "--", str(self.venv / "bin" / "roverd"), "token",
                 "--config", CONFIG_FILE, "--state-dir", STATE_DIR]
        if self.trial:
            self.say("would print the pairing URL:")
            self.run(token)
            return
        serving = self.at(STATE_DIR) / "remote_url"
        deadline = time.monotonic() + self.listen_wait_s
        while not serving.exists() and time.monotonic() < deadline:
            time.sleep(0.5)
        if not serving.exists():
            self.say(f"WARN       {SERVICE} is not listening after {self.listen_wait_s:.0f} s: see "
                     f"`journalctl -u {SERVICE} -f`; then `{shlex.join(token)}` prints the pairing URL")
            return
        self.say("the pairing URL (open it on the phone, on the rover's network):")
        self.run(token, check=False)


# ------------------------------------------------------------------------- the command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `roverd install` (and of `python3 -m roverd.app.setup.install`)."""
    parser.add_argument("--uninstall", action="store_true", help="remove what roverd install added")
    parser.add_argument("--root", default="/", help="install into this directory instead of the "
                        "system (created if missing): files are written there, commands printed as "
                        "`would ...`, none run (to try it, and for tests)")
    parser.add_argument("--camera", choices=("auto", "picamera2", "usb"), default="auto",
                        help="the camera the config names (auto: a camera module if one is "
                        "connected, else the first USB camera; under --root with none, the first "
                        "camera)")
    parser.add_argument("--usb-id", action="append", type=usb_id, default=None, metavar="VID:PID",
                        help=f"the Arduino's USB id for the udev rule (default: {', '.join(ARDUINO_IDS)})")
    parser.add_argument("--venv", default=None, help=f"the venv (default: {CHECKOUT / 'venv'})")
    parser.add_argument("--checkout", default=None,
                        help=f"the roverd checkout to install from (default: this one, {CHECKOUT})")


def run(args: argparse.Namespace, say: Callable[[str], None] = print) -> int:
    """Install or uninstall as the arguments say."""
    root = Path(args.root).resolve()
    if root == Path("/"):
        if os.geteuid() != 0:
            raise InstallError("roverd install changes the system (a user, a service, udev): run it as "
                               "root, `sudo python3 -m roverd.app.setup.install`, or try it with --root DIR")
        if shutil.which("systemctl") is None:
            raise InstallError("no systemctl here: roverd install sets up a systemd service "
                               "(Raspberry Pi OS / Debian 12)")
        runner: Runner = run_command
    else:
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InstallError(f"--root {args.root}: cannot create the directory ({error.strerror}); "
                               "pass a directory you can write to") from None
        runner = Printed(say)
        say(f"into the root {root}: files are written there; commands are printed, not run")
    checkout = Path(args.checkout).absolute() if getattr(args, "checkout", None) else CHECKOUT
    installer = Installer(root, runner, say, checkout=checkout,
                          venv=Path(args.venv).absolute() if args.venv else None,
                          camera=args.camera, usb_ids=args.usb_id or ARDUINO_IDS)
    if args.uninstall:
        from roverd.app.setup.uninstall import uninstall  # (it imports this module)

        return uninstall(installer)
    return installer.install()


def main(argv: Sequence[str] | None = None) -> int:
    """`python3 -m roverd.app.setup.install`: the same as `roverd install`, before roverd is installed."""
    parser = argparse.ArgumentParser(prog="python3 -m roverd.app.setup.install", description=DESCRIPTION)
    add_arguments(parser)
    try:
        return run(parser.parse_args(argv))
    except RoverError as error:
        print(f"roverd install: error: {error}", file=sys.stderr)
        return 2


DESCRIPTION = (
    "Set the rover up as a service, idempotently: the packages it needs, the roverd user (groups "
    "dialout, video, bluetooth), a venv with roverd from this checkout, /etc/roverd/config.toml "
    "with the real camera and the Arduino, a udev rule naming the Arduino /dev/roverd-arduino, "
    "the systemd unit enabled and started; then it prints the pairing URL. Run again, it changes "
    "only what is missing. --uninstall removes what it added (not the learned state)."
)

if __name__ == "__main__":
    sys.exit(main())
