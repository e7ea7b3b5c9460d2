"""Process pools whose workers run one compute thread per library and end when their parent dies."""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

PARENT_CHECK_S = 0.5  # how often a worker looks whether the process that started it is alive
MALLOC_ARENAS = 2
MMAP_THRESHOLD_BYTES = 256 * 1024

ONE_THREAD_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}
"""Read by OpenBLAS, OpenMP, MKL and OpenCV when they load: one compute thread each."""

_BLAS_SET = ("openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
             "scipy_openblas_set_num_threads", "openblas_set_num_threads64_")
_BLAS_GET = ("openblas_get_num_threads", "scipy_openblas_get_num_threads64_",
             "scipy_openblas_get_num_threads", "openblas_get_num_threads64_")


def _loaded_blas() -> list[ctypes.CDLL]:
    """The OpenBLAS libraries loaded in this process (Linux: from /proc/self/maps)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as handle:
            paths = {line.split()[-1] for line in handle if "openblas" in line.lower()}
    except OSError:
        return []
    libraries = []
    for path in sorted(paths):
        try:
            libraries.append(ctypes.CDLL(path))
        except OSError:
            continue
    return libraries


def _blas_call(names: tuple[str, ...], *args: int) -> list[int]:
    results = []
    for library in _loaded_blas():
        for name in names:
            function = getattr(library, name, None)
            if function is not None:
                results.append(int(function(*args) or 0))
                break
    return results


def pin_threads(environment: bool = True) -> None:
    """One BLAS and one OpenCV thread in this process, for libraries loaded later (the
    environment; `environment=False` leaves it, and so the processes this one starts, alone)
    and already loaded ones (OpenBLAS's and OpenCV's own calls).

    A worker is one of two busy processes on a 2-core Pi: with each library's default of a
    thread per core it would run three busy threads, and the daemon's loop would wait.
    """
    if environment:
        os.environ.update(ONE_THREAD_ENV)
    _blas_call(_BLAS_SET, 1)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(1)


def thread_counts() -> dict[str, int]:
    """This process's compute threads as the libraries report them (-1: not loaded), and its
    OS threads: what `pin_threads` is for."""
    blas = _blas_call(_BLAS_GET)
    cv2 = sys.modules.get("cv2")
    try:
        threads = len(os.listdir("/proc/self/task"))
    except OSError:
        threads = threading.active_count()
    return {
        "blas": max(blas) if blas else -1,
        "opencv": int(cv2.getNumThreads()) if cv2 is not None else -1,
        "threads": threads,
    }




def tune_malloc(arenas: int = MALLOC_ARENAS) -> bool:
    """Keep glibc's malloc from holding freed frames as resident memory: at most `arenas`
    arenas (M_ARENA_MAX; by default every thread that allocates may get one, up to 8 per
    core), and blocks of MMAP_THRESHOLD_BYTES and more always mapped on their own
    (M_MMAP_THRESHOLD: fixed, so freeing a 0.9 MB frame gives it back to the system instead
    of raising the threshold and keeping the next frames in the heap). False without glibc."""
    import ctypes.util

    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        # -8: M_ARENA_MAX, -3: M_MMAP_THRESHOLD in glibc's malloc.h
        return bool(libc.mallopt(-8, arenas)) and bool(libc.mallopt(-3, MMAP_THRESHOLD_BYTES))
    except (OSError, AttributeError):
        return False


def _init_worker(parent: int, give_back: bool = True) -> None:
    """Worker initializer: one thread per compute library, malloc that gives memory back
    (`give_back`), and an end with the parent."""
    if give_back and os.environ.get("ROVERD_MALLOC", "") != "default":
        tune_malloc()
    pin_threads()
    _watch_parent(parent)


def _watch_parent(parent: int) -> None:
    """End this worker as soon as its parent is gone.

    A daemon killed by SIGKILL (or crashing) cannot shut its pool down; its workers would
    live on as orphans (PPID 1), each holding a copy of the case table. The check is on the
    process id, so it does not depend on which thread of the parent started the worker.
    """

    def watch() -> None:
        while True:
            time.sleep(PARENT_CHECK_S)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="roverd-parent-watch", daemon=True).start()


def spawn_pool(workers: int = 1, *, give_back_memory: bool = True) -> ProcessPoolExecutor:
    """A pool with the spawn start method (no fork of a threaded process) whose workers run
    one BLAS and one OpenCV thread each and end by themselves when this process dies.

    `give_back_memory` tunes the workers' malloc (`tune_malloc`): right for the daemon's
    evolution worker, which counts against the rover's memory budget; wrong for a worker
    that renders a whole simulated story, where every frame-sized array would be mapped and
    faulted in anew (a quarter of an experiment's CPU time went to the kernel).
    """
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(os.getpid(), give_back_memory),
    )
