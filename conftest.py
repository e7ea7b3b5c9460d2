"""The test suite's plugins (the skip policy, tests/skip_policy.py, and pytester for its own
test), and the test process's compute threads: one BLAS and one OpenCV thread, as every
roverd command runs (`roverd.workers.pin_threads`).

The suite runs whole training sets in its own process (the runtime under virtual time), where
a library's thread per core competes with the suite's workers and daemons on a busy machine.
The environment is left alone, so each process a test starts pins itself as roverd does or
not at all (tests/app/test_workers.py checks that roverd does).
"""

import cv2  # noqa: F401  (loaded first, so that the pin reaches it)
import numpy  # noqa: F401

from roverd.workers import pin_threads

pytest_plugins = ["skip_policy", "pytester"]

pin_threads(environment=False)
