"""scripts/arm64-run: the root it runs in, what it installs there, what it compares, and that CI
runs it and fails (not skips) where it cannot run. The emulated run itself is CI's own step."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest
from scripts_module import load_script

ROOT = Path(__file__).resolve().parent.parent


script = load_script("arm64-run")


def test_the_root_runs_with_the_pi_4s_cpu_a_clean_environment_and_the_checkout_read_only() -> None:
    command = script.in_root(Path("/cache/run/root"), ["python", "-m", "pytest", "tests/core"],
                             {"CI": "true", "HOME": "/home/me", "PATH": "/host/bin"}, Path("/work/checkout"))
    assert command[:4] == ["unshare", "--mount", "--propagation", "private"]
    mounts = command[6]
    for step in ("mount -t proc proc /cache/run/root/proc", "mount -t tmpfs tmpfs /cache/run/root/tmp",
                 "mount -t tmpfs tmpfs /cache/run/root/dev/shm",
                 "mount --bind /work/checkout /cache/run/root/src",
                 "mount -o remount,bind,ro /cache/run/root/src"):
        assert step in mounts
    chrooted = command[command.index("chroot"):]
    assert chrooted[:6] == ["chroot", "/cache/run/root", "/usr/bin/env", "-i", "-C", "/src"]
    assert "QEMU_CPU=cortex-a72" in chrooted and "CI=true" in chrooted
    assert "PATH=/opt/venv/bin:/usr/bin:/bin" in chrooted  # none of this machine's paths
    assert not any("/host/bin" in part or "/home/me" in part for part in chrooted)
    assert chrooted[-4:] == ["python", "-m", "pytest", "tests/core"]
    # without a checkout: no bind mount, the root's own /
    bare = script.in_root(Path("/r"), ["python3", "-V"], {})
    assert "--bind" not in bare[6] and bare[bare.index("-C") + 1] == "/"


def test_the_test_runners_come_from_pyprojects_test_extra() -> None:
    runners = script.runners(ROOT / "pyproject.toml")
    assert [r.split(">")[0] for r in runners] == ["pytest", "pytest-asyncio", "pytest-timeout", "hypothesis"]
    assert all(">=" in r for r in runners)  # the extra's own bounds


def test_a_test_extra_without_a_runner_is_refused(tmp_path: Path) -> None:
    pyproject = tmp_path / "pyproject.toml"
    pyproject.write_text('[project]\nname = "x"\n[project.optional-dependencies]\ntest = ["pytest>=8"]\n')
    with pytest.raises(script.Failed, match="pytest-asyncio"):
        script.runners(pyproject)


def test_the_wheel_platforms_are_what_an_arm64_pip_accepts_on_the_roots_glibc() -> None:
    tags = script.platforms((2, 36))
    assert tags[0] == "manylinux2014_aarch64"
    assert tags[1:] == [f"manylinux_2_{m}_aarch64" for m in range(36, 16, -1)]
    with pytest.raises(script.Failed, match=r"2\.16"):
        script.platforms((2, 16))


def test_the_sim_drives_the_pinned_test_files_loop() -> None:
    sys.path.insert(0, str(ROOT / "tests" / "app"))
    try:
        from test_training_set import LOOP
    finally:
        sys.path.remove(str(ROOT / "tests" / "app"))
    assert script.TRACK == LOOP
    assert script.PINNED.split("::")[0] == "tests/app/test_training_set.py"
    assert "pinned" in script.PINNED.split("::")[1]


def sim_record(**changes: Any) -> dict[str, Any]:
    record: dict[str, Any] = {
        "track": "hexloop", "seed": 7, "case_counts": [15, 15, 15], "teacher_steps": 193,
        "demonstration_presses": 63, "demonstration_taps": 37, "road_samples": 30,
        "evolution_started_at": 37, "hands": "touch", "label_agreement": {"demonstration": [116, 163]},
        "corners_passed": 3, "corners_total": 12, "best_fitness": 0.4723,
        "fitness_curve": [0.95102937, 0.9187], "generations": 2, "seconds": 33.0,
    }
    record.update(changes)
    return record


def test_the_sims_must_agree_on_the_demonstration_and_the_first_scores_but_may_learn_apart() -> None:
    here = sim_record()
    # another run of the GA: other corners, another best fitness, other wall time
    line = script.compare(sim_record(corners_passed=2, best_fitness=0.4706, seconds=500.0,
                                     fitness_curve=[0.95103967, 0.9190]), here)
    assert "2 of 12 corners on aarch64, 3 of 12 here" in line and "teacher_steps 193" in line
    with pytest.raises(script.Failed, match="teacher_steps: 194 != 193"):
        script.compare(sim_record(teacher_steps=194), here)
    with pytest.raises(script.Failed, match="first generation"):
        script.compare(sim_record(fitness_curve=[0.9610, 0.9187]), here)
    # a curve that holds only the newest generations has no first one to compare
    script.compare(sim_record(generations=3000, fitness_curve=[0.5, 0.4]), sim_record(generations=3000))


@pytest.mark.parametrize("ci", ["true", ""])
def test_where_it_cannot_run_ci_fails_and_a_person_is_told_why(
    ci: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setattr(script.os, "geteuid", lambda: 1000)  # not root
    code = script.main(["--cache", str(tmp_path)], env={"CI": ci, "HOME": str(tmp_path)})
    err = capsys.readouterr().err
    assert "needs root" in err
    if ci:
        assert code == 1 and "FAILED" in err and "CI=true" in err
    else:
        assert code == 0 and "skipped" in err
    assert not list(tmp_path.iterdir())  # nothing made


def test_ci_runs_it_after_the_test_suite() -> None:
    steps = [line.strip() for line in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
             if line.strip() and not line.lstrip().startswith("#")]
    test_step = steps.index("./dev test -q")
    arm64 = [i for i, step in enumerate(steps) if "scripts/arm64-run" in step]
    assert arm64 and arm64[0] > test_step


def test_the_cache_follows_xdg_and_home() -> None:
    assert script.cache_dir({"XDG_CACHE_HOME": "/x"}) == Path("/x/roverd-arm64")
    assert script.cache_dir({"HOME": "/home/me"}) == Path("/home/me/.cache/roverd-arm64")
