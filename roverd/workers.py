"""Process pools whose workers end by themselves when the process that started them dies."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

PARENT_CHECK_S = 0.5  # how often a worker looks whether the process that started it is alive


def _watch_parent(parent: int) -> None:
    """Worker initializer: end this worker as soon as its parent is gone.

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


def spawn_pool(workers: int = 1) -> ProcessPoolExecutor:
    """A pool with the spawn start method (no fork of a threaded process) whose workers end
    by themselves when this process dies."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_watch_parent,
        initargs=(os.getpid(),),
    )
