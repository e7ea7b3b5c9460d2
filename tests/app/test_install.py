"""`roverd install`: into a temporary root only; a second run changes nothing; --uninstall."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

from roverd.app.cli.command import main
from roverd.app.config import load_config
from roverd.app.setup.install import (
    CHECKOUT,
    CONFIG_FILE,
    MANIFEST_FILE,
    UDEV_RULE_FILE,
    UNIT_FILE,
    WANTS_LINK,
    Installer,
)
from roverd.app.setup.install_host import ARDUINO_LINK, InstallError, packages_of
from roverd.app.setup.uninstall import uninstall as uninstall_from

VENV = Path(sys.executable).parent.parent  # its bin/roverd exists, for systemd-analyze verify
SCRIPT = CHECKOUT / "scripts" / "install-system-deps"
CHECKOUT_FILES = ("pyproject.toml", "config.toml", "systemd/roverd.service", "scripts/install-system-deps")


def copy_checkout(into: Path) -> Path:
    """The files of this checkout the installer reads, copied into `into`."""
    for name in CHECKOUT_FILES:
        (into / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(CHECKOUT / name, into / name)
    return into


def checkout_to_install_from() -> Path:
    """This checkout, or, when it is under /tmp (which the installer rightly refuses: the unit's
    PrivateTmp=yes hides it from the daemon), a copy of the files the installer reads in
    /dev/shm, a tmpfs the unit does not hide (removed at exit)."""
    real = CHECKOUT.resolve()
    if not (real.is_relative_to("/tmp") or real.is_relative_to("/var/tmp")):
        return CHECKOUT
    import atexit
    import tempfile

    copy = copy_checkout(Path(tempfile.mkdtemp(prefix="roverd-checkout-", dir="/dev/shm")))
    atexit.register(shutil.rmtree, copy, True)
    return copy


SOURCE = checkout_to_install_from()
SYSTEM_COMMANDS = ("useradd", "usermod", "userdel", "gpasswd", "systemctl", "udevadm", "runuser",
                   "apt-get", "bash", "python3", "dpkg-query")


def seeded_root(tmp_path: Path) -> Path:
    """A root with the groups a Debian system has (bluez's included), no roverd user."""
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "etc/passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (root / "etc/group").write_text("root:x:0:\ndialout:x:20:\nvideo:x:44:pi\nbluetooth:x:112:\n")
    return root


def tree(root: Path) -> dict[str, str]:
    """Every file under root and its SHA-256 (symlinks by their target)."""
    out = {}
    for path in sorted(root.rglob("*")):
        if path.is_symlink():
            out[str(path.relative_to(root))] = f"-> {os.readlink(path)}"
        elif path.is_file():
            out[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


class FakeSystem:
    """The runner on a system that is `root`: each command does to root's files what it does to
    a Debian system's (useradd adds to /etc/passwd, systemctl enable makes the wants link, the
    started daemon leaves its address in the state directory), and is recorded."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.commands: list[list[str]] = []

    def at(self, path: str) -> Path:
        return self.root / path.lstrip("/")

    def __call__(self, command: Sequence[str], *, check: bool = True) -> int:
        command = list(command)
        self.commands.append(command)
        name = command[0]
        if name == "bash":  # scripts/install-system-deps GROUP...
            status = self.at("/var/lib/dpkg/status")
            status.parent.mkdir(parents=True, exist_ok=True)
            for group in command[2:]:
                for package in packages_of(group, SCRIPT):
                    with status.open("a") as out:
                        out.write(f"Package: {package}\nStatus: install ok installed\n\n")
        elif name == "useradd":
            with self.at("/etc/passwd").open("a") as out:
                out.write(f"{command[-1]}:x:990:990::/var/lib/roverd:/usr/sbin/nologin\n")
            with self.at("/etc/group").open("a") as out:
                out.write(f"{command[-1]}:x:990:\n")
        elif name == "usermod":
            groups, user = command[3].split(","), command[4]
            lines = self.at("/etc/group").read_text().splitlines()
            edited = [line + ("," if not line.endswith(":") else "") + user
                      if line.split(":")[0] in groups else line for line in lines]
            self.at("/etc/group").write_text("\n".join(edited) + "\n")
        elif name == "userdel":
            lines = self.at("/etc/passwd").read_text().splitlines()
            kept = [line for line in lines if not line.startswith(f"{command[-1]}:")]
            self.at("/etc/passwd").write_text("\n".join(kept) + "\n")
        elif name == "python3" and command[1:3] == ["-m", "venv"]:
            venv = self.at(command[-1])
            (venv / "bin").mkdir(parents=True)
            site = "true" if "--system-site-packages" in command else "false"
            (venv / "pyvenv.cfg").write_text(f"home = /usr/bin\ninclude-system-site-packages = {site}\n")
        elif command[:3] == ["systemctl", "enable", "--now"]:
            link = self.at(WANTS_LINK)
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(UNIT_FILE)
            self.at("/var/lib/roverd").mkdir(parents=True, exist_ok=True)
            self.at("/var/lib/roverd/remote_url").write_text('{"pid": 1, "host": "0.0.0.0", "port": 8080}')
        elif command[:3] == ["systemctl", "disable", "--now"]:
            self.at(WANTS_LINK).unlink()
        return 0


def install(root: Path, system: FakeSystem, **kw: object) -> tuple[int, list[str]]:
    said: list[str] = []
    installer = Installer(root, system, said.append, checkout=SOURCE, venv=Path("/opt/roverd/venv"),
                          **kw)  # type: ignore[arg-type]
    return installer.install(), said


def uninstall(root: Path, system: FakeSystem) -> list[str]:
    said: list[str] = []
    installer = Installer(root, system, said.append, checkout=SOURCE, venv=Path("/opt/roverd/venv"))
    assert uninstall_from(installer) == 0
    return said


def test_a_second_install_changes_nothing_and_runs_only_the_pairing_url(tmp_path: Path) -> None:
    root = seeded_root(tmp_path)
    system = FakeSystem(root)
    code, said = install(root, system, camera="usb")
    assert code == 0
    names = [" ".join(c[:3]) for c in system.commands]
    assert names[0].startswith("bash ") and system.commands[0][2:] == ["rover"]
    assert names[1:4] == ["useradd --system --user-group", "usermod --append --groups",
                          "python3 -m venv"]
    assert system.commands[2] == ["usermod", "--append", "--groups", "dialout,video,bluetooth", "roverd"]
    assert ["systemctl", "enable", "--now", "roverd"] in system.commands
    assert system.commands[-1][:4] == ["runuser", "-u", "roverd", "--"]
    assert system.commands[-1][-5:] == ["token", "--config", CONFIG_FILE, "--state-dir", "/var/lib/roverd"]
    assert said[-1] == "done: 9 changes"
    before = tree(root)

    system.commands.clear()
    code, again = install(root, system, camera="usb")
    assert code == 0
    assert [c[:2] for c in system.commands] == [["runuser", "-u"]]  # only the pairing URL
    assert tree(root) == before
    assert again[-1] == "nothing changed"
    assert all(line.startswith(("ok ", "the pairing URL")) for line in again[:-1]), again
    assert "ok         user roverd in dialout, video, bluetooth" in again


def test_uninstall_removes_what_install_added_and_keeps_the_learned_state(tmp_path: Path) -> None:
    root = seeded_root(tmp_path)
    system = FakeSystem(root)
    install(root, system, camera="usb")
    (root / "var/lib/roverd/cases.npz").write_bytes(b"learned")
    system.commands.clear()
    said = uninstall(root, system)
    assert system.commands == [
        ["systemctl", "disable", "--now", "roverd"], ["systemctl", "daemon-reload"],
        ["udevadm", "control", "--reload"], ["userdel", "roverd"],
    ]
    for path in (UNIT_FILE, UDEV_RULE_FILE, CONFIG_FILE, MANIFEST_FILE, "/opt/roverd/venv", "/etc/roverd"):
        assert not (root / path.lstrip("/")).exists(), path
    assert (root / "var/lib/roverd/cases.npz").read_bytes() == b"learned"
    assert any(line.startswith("kept       /var/lib/roverd") for line in said)
    system.commands.clear()
    assert uninstall(root, system)[-1].startswith("nothing to remove")
    assert system.commands == []


def test_an_edited_config_is_kept_by_uninstall_and_by_a_second_install(tmp_path: Path) -> None:
    root = seeded_root(tmp_path)
    system = FakeSystem(root)
    install(root, system, camera="usb")
    config = root / CONFIG_FILE.lstrip("/")
    config.write_text(config.read_text().replace('source = "0"', 'source = "/dev/video2"'))
    edited = config.read_text()
    _, said = install(root, system, camera="usb")
    assert config.read_text() == edited
    assert f"ok         {CONFIG_FILE} kept as it is" in said
    said = uninstall(root, system)
    assert config.read_text() == edited
    assert f"kept       {CONFIG_FILE}: edited since roverd install wrote it; remove it by hand" in said


def test_a_camera_module_gets_picamera2_and_a_venv_with_the_system_site_packages(tmp_path: Path) -> None:
    root = seeded_root(tmp_path)
    for n, name in ((0, "unicam-image"), (10, "bcm2835-codec-decode")):
        (root / f"sys/class/video4linux/video{n}").mkdir(parents=True)
        (root / f"sys/class/video4linux/video{n}/name").write_text(name + "\n")
    system = FakeSystem(root)
    install(root, system)  # camera auto
    assert system.commands[0][2:] == ["rover", "picamera2"]
    assert ["python3", "-m", "venv", "--system-site-packages", "/opt/roverd/venv"] in system.commands
    config = load_config(str(root / CONFIG_FILE.lstrip("/")))
    assert (config.camera.backend, config.camera.source) == ("picamera2", "0")
    assert config.camera.lock == "after_train_vision"  # a real camera's colours held (docs/daemon.md)


def test_a_usb_camera_is_named_by_id_and_no_camera_is_an_error_with_the_fix(tmp_path: Path) -> None:
    root = seeded_root(tmp_path)
    with pytest.raises(InstallError, match=r"no camera found .* --camera picamera2 .* or --camera usb"):
        install(root, FakeSystem(root))
    device = root / "sys/devices/usb1/1-1:1.0/video4linux/video0"
    (device / "device").mkdir(parents=True)
    (root / "sys/bus/usb/drivers/uvcvideo").mkdir(parents=True)
    (device / "device" / "driver").symlink_to(root / "sys/bus/usb/drivers/uvcvideo")
    (root / "sys/class/video4linux").mkdir(parents=True)
    (root / "sys/class/video4linux/video0").symlink_to(device)
    by_id = root / "dev/v4l/by-id/usb-046d_C270-video-index0"
    by_id.parent.mkdir(parents=True)
    by_id.symlink_to("../../video0")
    install(root, FakeSystem(root))
    config = load_config(str(root / CONFIG_FILE.lstrip("/")))
    assert config.camera.backend == "opencv"
    assert config.camera.source == "/dev/v4l/by-id/usb-046d_C270-video-index0"


def test_the_installed_config_is_the_shipped_one_with_the_real_devices(tmp_path: Path) -> None:
    root = seeded_root(tmp_path)
    install(root, FakeSystem(root), camera="usb")
    written = load_config(str(root / CONFIG_FILE.lstrip("/")))
    shipped = load_config(str(CHECKOUT / "config.toml"))
    assert (written.link.kind, written.link.port) == ("serial", ARDUINO_LINK)
    assert (written.camera.backend, written.camera.source) == ("opencv", "0")
    same = written.model_copy(update={"link": shipped.link, "camera": shipped.camera})
    assert same == shipped  # nothing else differs
    rule = (root / UDEV_RULE_FILE.lstrip("/")).read_text()
    assert 'ATTRS{idVendor}=="2341", ATTRS{idProduct}=="0043", SYMLINK+="roverd-arduino"' in rule


def test_the_package_groups_are_the_scripts_own() -> None:
    for group in ("rover", "picamera2"):
        listed = subprocess.run(["bash", str(SCRIPT), "--list", group], capture_output=True, text=True,
                                timeout=30, check=True).stdout.split()
        assert packages_of(group, SCRIPT) == listed


def test_a_venv_under_home_or_no_checkout_is_refused_with_the_fix(tmp_path: Path) -> None:
    with pytest.raises(InstallError, match=r"ProtectHome=yes hides /home .* clone roverd to /opt/roverd"):
        Installer(tmp_path, FakeSystem(tmp_path), checkout=SOURCE, venv=Path("/home/pi/venv"))
    with pytest.raises(InstallError, match=r"is not a roverd checkout \(no pyproject.toml, config.toml"):
        Installer(tmp_path, FakeSystem(tmp_path), checkout=tmp_path)


def fake_bin(tmp_path: Path) -> tuple[Path, Path]:
    """A PATH of only fakes of the system's commands: each one run leaves its name in `ran`."""
    bin_dir, ran = tmp_path / "bin", tmp_path / "ran"
    bin_dir.mkdir()
    for name in SYSTEM_COMMANDS:
        tool = bin_dir / name
        tool.write_text(f"#!/bin/sh\necho {name} \"$@\" >> {ran}\n")
        tool.chmod(0o755)
    return bin_dir, ran


def test_install_into_a_root_runs_nothing_and_writes_a_unit_systemd_accepts(tmp_path: Path) -> None:
    """`python3 -m roverd.app.setup.install` as the OS's python3 runs it (no site packages: no
    pydantic) into --root: no system command runs, twice; the written unit verifies."""
    root = seeded_root(tmp_path)
    bin_dir, ran = fake_bin(tmp_path)
    env = {"PATH": str(bin_dir), "PYTHONPATH": str(CHECKOUT), "HOME": str(tmp_path)}
    command = [sys.executable, "-S", "-m", "roverd.app.setup.install", "--root", str(root), "--camera", "usb",
               "--venv", str(VENV), "--checkout", str(SOURCE)]
    first = subprocess.run(command, capture_output=True, text=True, env=env, timeout=60, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert not ran.exists(), ran.read_text()
    out = first.stdout.splitlines()
    assert "would run  useradd --system --user-group --home-dir /var/lib/roverd --no-create-home " \
           "--shell /usr/sbin/nologin roverd" in out
    assert "would run  systemctl enable --now roverd" in out
    assert out[-2].startswith("would run  runuser -u roverd -- ") and out[-2].endswith(
        "token --config /etc/roverd/config.toml --state-dir /var/lib/roverd")
    files = tree(root)
    second = subprocess.run(command, capture_output=True, text=True, env=env, timeout=60, cwd=tmp_path)
    assert second.returncode == 0 and not ran.exists()
    assert tree(root) == files
    for line in (f"ok         {CONFIG_FILE} kept as it is",
                 f"ok         {UNIT_FILE} (ExecStart {VENV}/bin/roverd)"):
        assert line in second.stdout.splitlines()
    again = ["install", "--root", str(root), "--camera", "usb", "--venv", str(VENV),
             "--checkout", str(SOURCE)]
    assert main(again) == 0
    assert tree(root) == files

    tool = shutil.which("systemd-analyze")
    if tool is None:
        if os.environ.get("CI") == "true":
            pytest.fail("systemd-analyze missing: run scripts/install-system-deps test (package systemd)")
        pytest.skip("systemd-analyze not installed (package systemd)")
    unit = root / UNIT_FILE.lstrip("/")
    assert f"ExecStart={VENV}/bin/roverd run --config /etc/roverd/config.toml" in unit.read_text()
    result = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True, timeout=60,
                            cwd=tmp_path)
    complaints = (result.stdout + result.stderr).strip()
    assert result.returncode == 0 and not complaints, complaints


def test_a_trial_root_is_created_takes_no_camera_and_says_would_for_what_it_only_printed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "not" / "there"
    trial = ["install", "--root", str(root), "--venv", str(VENV), "--checkout", str(SOURCE)]
    assert main(trial) == 0  # no camera under root
    out = capsys.readouterr().out.splitlines()
    assert root.is_dir()
    assert f"WARN       no camera found under {root}: the config names the first camera; on the rover " \
           "connect it, or pass --camera picamera2 or --camera usb" in out
    config = load_config(str(root / CONFIG_FILE.lstrip("/")))
    assert (config.camera.backend, config.camera.source) == ("opencv", "0")
    for line in ("would      create user roverd", "would      add user roverd to dialout, video, bluetooth",
                 "would      enable and start roverd.service", "would print the pairing URL:"):
        assert line in out, line
    assert any(line.startswith("would      install packages ") for line in out), out
    # nothing that only was printed is told as done; the files written under the root are
    claimed = [line for line in out if line.startswith("changed ")]
    assert claimed and all(" written" in line for line in claimed), claimed
    assert out[-1].startswith("tried: ") and "only printed" in out[-1]


def test_a_checkout_or_venv_under_tmp_is_refused_with_the_fix(tmp_path: Path) -> None:
    import tempfile

    with pytest.raises(InstallError, match=r"venv /tmp/roverd/venv: the unit's PrivateTmp=yes .* "
                                           r"clone roverd to /opt/roverd"):
        Installer(tmp_path, FakeSystem(tmp_path), checkout=SOURCE, venv=Path("/tmp/roverd/venv"))
    checkout = Path(tempfile.mkdtemp(prefix="roverd-checkout-", dir="/tmp"))
    try:
        copy_checkout(checkout)
        with pytest.raises(InstallError, match=rf"checkout {checkout}: the unit's PrivateTmp=yes"):
            Installer(tmp_path, FakeSystem(tmp_path), checkout=checkout, venv=Path("/opt/roverd/venv"))
    finally:
        shutil.rmtree(checkout)
