"""The real camera: cv2.VideoCapture in a worker thread, newest frame only, reopen with backoff.

The source is a device index ("0"), a device path (/dev/video0), a video file, or a
GStreamer pipeline (any string containing "!"). Frames are never queued: a frame the
event loop did not take before the next one arrived is dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from roverd.errors import CameraError
from roverd.ports import EventSink, Frame, FrameSlot, logging_sink


class Capture(Protocol):
    """The part of cv2.VideoCapture the adapter uses."""

    def isOpened(self) -> bool: ...

    def read(self) -> tuple[bool, Any]: ...

    def release(self) -> None: ...

    def set(self, prop: int, value: float) -> bool: ...


def parse_source(source: str) -> int | str:
    """A device index for a plain number, else the string (path, file, pipeline)."""
    text = source.strip()
    if not text:
        raise CameraError("[camera] source is empty: use a device index, a path or a pipeline")
    if text.isdigit():
        return int(text)
    return text


def open_capture(source: str, width: int, height: int, fps: float) -> Capture:
    """Open `source` with OpenCV (GStreamer for pipelines, V4L2 for devices when available)."""
    import cv2

    # OpenCV prints its own warnings on stderr at every failed open; the adapter logs
    # each failure as an event instead.
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    parsed = parse_source(source)
    if isinstance(parsed, int):
        capture = cv2.VideoCapture(parsed)
    elif "!" in parsed:
        capture = cv2.VideoCapture(parsed, cv2.CAP_GSTREAMER)
    else:
        capture = cv2.VideoCapture(parsed)
    if capture.isOpened() and not (isinstance(parsed, str) and "!" in parsed):
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        capture.set(cv2.CAP_PROP_FPS, fps)
    return capture


class CvCamera:
    """A Camera (roverd.ports) over OpenCV; `opener` is injectable for tests."""

    def __init__(
        self,
        source: str,
        *,
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        stale_after_s: float = 0.5,
        reopen_initial_s: float = 0.5,
        reopen_max_s: float = 8.0,
        log: EventSink | None = None,
        opener: Callable[[], Capture] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source = source
        self.size = (width, height)
        self.stale_after_s = stale_after_s
        self.reopen_initial_s = reopen_initial_s
        self.reopen_max_s = reopen_max_s
        self.log = log or logging_sink(__name__)
        self._opener = opener or (lambda: open_capture(source, width, height, fps))
        self._clock = clock
        self._slot = FrameSlot(f"camera {source}")
        self._seq = -1
        self._times: deque[float] = deque(maxlen=31)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.reopens = 0
        self.detail = "not started"

    # ------------------------------------------------------------------ Camera port

    async def start(self) -> None:
        """Start the reader thread (returns at once; frames follow when the device opens)."""
        if self._thread is not None:
            return
        self._loop = asyncio.get_running_loop()
        self._slot.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._reader, name="camera-reader", daemon=True)
        self._thread.start()

    async def close(self) -> None:
        """Stop the reader thread and release the device."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, 5.0)
        self._slot.close()

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first one."""
        return self._slot.latest()

    async def next_frame(self, after_seq: int) -> Frame:
        """Wait for a frame newer than `after_seq`."""
        return await self._slot.next_frame(after_seq)

    @property
    def fps(self) -> float:
        """Frames per second over the last 30 frames (0 when stale)."""
        if len(self._times) < 2 or self.stale:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0

    @property
    def stale(self) -> bool:
        """True when no frame arrived for `stale_after_s`."""
        frame = self._slot.latest()
        return frame is None or self._clock() - frame.t > self.stale_after_s

    # ------------------------------------------------------------------ the reader thread

    def _reader(self) -> None:
        backoff = self.reopen_initial_s
        while not self._stop.is_set():
            capture: Capture | None = None
            try:
                capture = self._opener()
                if not capture.isOpened():
                    raise CameraError(f"camera {self.source}: cannot open")
                self.detail = "open"
                self.log("camera_open", source=self.source)
                while not self._stop.is_set():
                    ok, image = capture.read()
                    if not ok or image is None:
                        raise CameraError(f"camera {self.source}: read failed")
                    backoff = self.reopen_initial_s
                    self._deliver(np.ascontiguousarray(image, dtype=np.uint8))
            except Exception as error:  # any device failure: release and reopen with backoff
                self.detail = str(error)
                self.reopens += 1
                self.log(
                    "camera_reopen",
                    level="warning",
                    source=self.source,
                    error=str(error),
                    retry_in_s=backoff,
                )
                if self._stop.wait(backoff):
                    break
                backoff = min(backoff * 2.0, self.reopen_max_s)
            finally:
                if capture is not None:
                    capture.release()
        self.detail = "closed"

    def _deliver(self, image: np.ndarray[Any, np.dtype[np.uint8]]) -> None:
        now = self._clock()
        self._seq += 1
        frame = Frame(image=image, t=now, seq=self._seq)
        self._times.append(now)
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop is shutting down
            loop.call_soon_threadsafe(self._slot.publish, frame)
