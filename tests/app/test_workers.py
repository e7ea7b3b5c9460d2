"""The process pool's workers: one BLAS and one OpenCV thread each, whatever the cores."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from roverd.workers import ONE_THREAD_ENV, spawn_pool, thread_counts

pytestmark = pytest.mark.timeout(120)


def busy_worker() -> dict[str, int]:
    """In the worker: the work an evolution or experiment chunk does (matrix products,
    OpenCV filters), then the threads its libraries run."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    a = rng.random((300, 300))
    for _ in range(10):
        a = (a @ a) / 300.0
    image = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for _ in range(10):
        cv2.GaussianBlur(image, (9, 9), 0)
    return thread_counts()


@pytest.mark.expected_skip(reason="Linux only")
@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc (Linux)")
def test_a_pool_worker_runs_one_blas_and_one_opencv_thread() -> None:
    with spawn_pool() as pool:
        counts = pool.submit(busy_worker).result(timeout=90)
    # Without pinning, each library starts a thread per core (3 busy threads on 2 cores).
    assert counts["blas"] == 1 and counts["opencv"] == 1, counts
    assert counts["threads"] <= 2, counts  # the worker's own thread and its parent watch


@pytest.mark.expected_skip(reason="glibc only")
def test_malloc_is_tuned_to_give_freed_frames_back_on_glibc() -> None:
    import platform

    from roverd.workers import tune_malloc

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert tune_malloc() is True  # both options taken (the effect is `roverd bench`'s memory)


def test_a_roverd_command_runs_one_blas_and_one_opencv_thread(tmp_path: Path) -> None:
    # the daemon decides in its own process: a threaded BLAS there waits for busy cores
    script = ("import json, sys\n"
              "import cv2, numpy\n"  # loaded before, as every command's modules load them
              "from roverd.app.cli.command import main\n"
              "from roverd.workers import thread_counts\n"
              "main(['config', 'check', sys.argv[1]])\n"
              "print(json.dumps(thread_counts()))\n")
    config = tmp_path / "roverd.toml"
    config.write_text("", encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ONE_THREAD_ENV}
    done = subprocess.run([sys.executable, "-c", script, str(config)], capture_output=True, text=True,
                          env=env, timeout=90, check=True)
    counts = json.loads(done.stdout.strip().splitlines()[-1])
    assert counts["blas"] == 1 and counts["opencv"] == 1, (counts, done.stderr)
