"""scripts/check-arm64-wheels: the pip command it builds from pyproject.toml, and its argument checks."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from scripts_module import load_script

ROOT = Path(__file__).resolve().parent.parent


script = load_script("check-arm64-wheels")
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]


class Recorder:
    """Stands in for subprocess.run: records the command, returns `code`."""

    def __init__(self, code: int = 0, wheels: tuple[str, ...] = ()) -> None:
        self.code = code
        self.wheels = wheels
        self.commands: list[list[str]] = []

    def __call__(self, command: list[str], check: bool = False) -> Any:
        self.commands.append(command)
        dest = Path(command[command.index("--dest") + 1])
        for name in self.wheels:
            (dest / name).write_bytes(b"")
        return subprocess.CompletedProcess(command, self.code)


def values_of(command: list[str], flag: str) -> list[str]:
    return [command[i + 1] for i, part in enumerate(command) if part == flag]


def test_default_command_is_wheels_only_for_arm64_cpython_311(capsys: pytest.CaptureFixture[str]) -> None:
    run = Recorder(wheels=("numpy-2.0-cp311-cp311-manylinux_2_17_aarch64.whl",))
    assert script.main([], run=run) == 0
    (command,) = run.commands
    assert command[:4] == [sys.executable, "-m", "pip", "download"]
    assert "--only-binary=:all:" in command
    # every manylinux tag Debian 12's glibc 2.36 accepts, newest first
    expected = [f"manylinux_2_{m}_aarch64" for m in range(36, 16, -1)] + ["manylinux2014_aarch64"]
    assert values_of(command, "--platform") == expected
    assert values_of(command, "--python-version") == ["3.11"]
    assert values_of(command, "--implementation") == ["cp"]
    # every runtime dependency, and none of the test tools (the rover does not install them)
    assert command[-len(PROJECT["dependencies"]):] == PROJECT["dependencies"]
    assert not any(r in command for r in PROJECT["optional-dependencies"]["test"])
    assert f"ok: {len(PROJECT['dependencies'])} requirements resolve to 1 wheels" in capsys.readouterr().out


def test_platforms_python_and_extras_are_passed_through() -> None:
    run = Recorder()
    argv = ["--platform", "manylinux_2_28_aarch64", "--python-version", "3.12", "--extra", "cluster"]
    assert script.main(argv, run=run) == 0
    (command,) = run.commands
    assert values_of(command, "--platform") == ["manylinux_2_28_aarch64"]
    assert values_of(command, "--python-version") == ["3.12"]
    assert PROJECT["optional-dependencies"]["cluster"][0] in command


def test_a_missing_wheel_fails_naming_the_target(capsys: pytest.CaptureFixture[str]) -> None:
    assert script.main([], run=Recorder(code=1)) == 1
    target = "manylinux_2_36_aarch64/.../manylinux2014_aarch64, CPython 3.11"
    assert f"no wheel for {target}" in capsys.readouterr().err


def test_dry_run_prints_and_runs_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    run = Recorder()
    assert script.main(["--dry-run"], run=run) == 0
    assert run.commands == []
    assert "pip download --only-binary=:all:" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--python-version", "3"], "give major.minor"),
        (["--python-version", "311"], "give major.minor"),
        (["--platform", "linux aarch64"], "not a wheel platform tag"),
        (["--extra", "nope"], "no such extra (it has: cluster, test)"),
        (["--pyproject", "/nonexistent/pyproject.toml"], "cannot read [project]"),
    ],
)
def test_bad_arguments_exit_2_with_the_fix(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    run = Recorder()
    assert script.main(argv, run=run) == 2
    assert message in capsys.readouterr().err
    assert run.commands == []


def test_a_pyproject_without_dependencies_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "x"\n', encoding="utf-8")
    assert script.main(["--pyproject", str(tmp_path / "pyproject.toml")], run=Recorder()) == 2
    assert "lists no dependencies" in capsys.readouterr().err
