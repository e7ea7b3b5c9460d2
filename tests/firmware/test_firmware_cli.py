"""`roverd firmware build|flash`: the build products, the avrdude command, the error messages."""

from __future__ import annotations

from pathlib import Path

import pytest

from roverd.app.cli import main
from roverd.app.firmware import (
    BuildError,
    FirmwareBuild,
    firmware_version,
    flash_command,
    flash_firmware,
    require_tool,
)
from roverd.errors import LinkError, ToolMissingError


def test_build_command_prints_the_products(
    firmware: FirmwareBuild, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["firmware", "build", "--build-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [
        f"roverd-motor {firmware_version()}",
        f"elf {tmp_path / 'roverd_motor.elf'}",
        f"hex {tmp_path / 'roverd_motor.hex'}",
    ]
    assert (tmp_path / "core" / "core.a").is_file()


def test_flash_uses_the_uno_bootloader_settings(firmware: FirmwareBuild, tmp_path: Path) -> None:
    port = tmp_path / "ttyACM0"
    port.touch()
    calls: list[list[str]] = []

    def runner(command: list[str]) -> int:
        calls.append(command)
        return 0

    flash_firmware(str(port), firmware.hex, runner=runner)
    assert calls == [flash_command(str(port), firmware.hex)]
    assert calls[0][:9] == ["avrdude", "-p", "atmega328p", "-c", "arduino", "-P", str(port), "-b", "115200"]
    assert calls[0][-1] == f"flash:w:{firmware.hex}:i"
    with pytest.raises(LinkError, match="avrdude failed \\(exit 1\\)"):
        flash_firmware(str(port), firmware.hex, runner=lambda cmd: 1)


def test_flash_names_a_missing_port_and_a_missing_image(
    firmware: FirmwareBuild, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(tmp_path / "ttyACM9")
    with pytest.raises(LinkError, match="ttyACM9 does not exist; plug in the board"):
        flash_firmware(missing, firmware.hex, runner=lambda cmd: 0)
    with pytest.raises(BuildError, match="run `roverd firmware build` first"):
        flash_firmware(missing, tmp_path / "none.hex", runner=lambda cmd: 0)
    code = main(["firmware", "flash", "--port", missing, "--build-dir", str(tmp_path / "b")])
    assert code == 2
    assert "ttyACM9 does not exist" in capsys.readouterr().err


def test_a_missing_tool_names_its_package() -> None:
    with pytest.raises(ToolMissingError, match="install the Debian package avrdude-nope"):
        require_tool("roverd-no-such-tool", "avrdude-nope")
