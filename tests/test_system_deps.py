"""scripts/install-system-deps: the rover's packages apart from those only the tests need."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "install-system-deps"


def listed(group: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT), "--list", group], capture_output=True, text=True, timeout=30)


def packages(group: str) -> set[str]:
    result = listed(group)
    assert result.returncode == 0, result.stderr
    return set(result.stdout.split())


def test_the_rover_gets_no_test_only_package_and_the_tests_get_the_firmware_tools() -> None:
    rover, firmware, test = packages("rover"), packages("firmware"), packages("test")
    assert {"python3-venv", "bluez"} <= rover
    assert not rover & {"chromium", "simavr", "libsimavr-dev", "gcc-avr", "avrdude"}
    assert {"gcc-avr", "avr-libc", "arduino-core-avr", "avrdude", "make"} <= firmware
    assert firmware <= test  # the firmware tests build the sketch
    assert {"chromium", "simavr", "libsimavr-dev", "libsimavrparts1", "systemd"} <= test
    assert packages("picamera2") == {"python3-picamera2"}
    # scripts/arm64-run's own: the emulator and the root's builder, no test's and no rover's
    assert packages("arm64") == {"qemu-user-static", "mmdebstrap"}


def test_an_unknown_group_names_the_groups() -> None:
    result = listed("robot")
    assert result.returncode == 2
    assert "unknown group 'robot'; use rover, picamera2, firmware, test or arm64" in result.stderr
