"""The camera watch: fresh frames or a camera fault, and the video the remotes show."""

from __future__ import annotations

import asyncio
import contextlib

from roverd.app.daemon.shared import Daemon
from roverd.core import mode_events
from roverd.ports import Frame


class CameraWatch:
    """Starts the camera, raises a `camera` fault when frames stop and clears it when they
    come back, and sends every remote the video at `remote.frame_rate`."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.stale = False
        self.last_frame_at: float | None = None  # the loop's time of the newest frame

    async def run(self) -> None:
        """Watch the camera until cancelled; the camera is closed on the way out."""
        d = self.daemon
        camera = d.devices.camera
        await camera.start()
        loop = asyncio.get_running_loop()
        stale_after = d.config.camera.stale_after_s
        seq = -1
        started = loop.time()
        frame_period = 1.0 / d.config.remote.frame_rate
        next_video = 0.0
        try:
            while True:
                d.beat("camera")
                since = self.last_frame_at if self.last_frame_at is not None else started
                if self.stale:
                    frame = await camera.next_frame(seq)
                else:
                    try:
                        async with asyncio.timeout_at(since + stale_after):
                            frame = await camera.next_frame(seq)
                    except TimeoutError:
                        self.stale = True
                        detail = f"no frame for {stale_after:g} s"
                        d.log("camera_stale", level="warning", detail=detail)
                        d.events.put_nowait(mode_events.FaultRaised("camera", detail))
                        continue
                seq = frame.seq
                self.last_frame_at = loop.time()
                if self.stale:
                    self.stale = False
                    d.log("camera_fresh", seq=seq)
                    d.events.put_nowait(mode_events.FaultCleared("camera"))
                if d.devices.remotes and self.last_frame_at >= next_video:
                    next_video = self.last_frame_at + frame_period
                    await self._publish_video(frame)
        finally:
            with contextlib.suppress(Exception):
                await camera.close()

    async def _publish_video(self, frame: Frame) -> None:
        d = self.daemon
        encode = d.devices.encode_video
        if encode is None:
            return
        jpeg = await asyncio.to_thread(encode, frame.image, d.config.remote.jpeg_quality)
        for remote in d.devices.remotes:
            remote.publish_frame(jpeg, frame.seq)

    def fresh_frame(self, what: str) -> Frame | None:
        """The newest frame if the camera is fresh; else None, and the operator is told."""
        d = self.daemon
        frame = d.devices.camera.latest()
        if frame is None or self.stale:
            d.state.tell(f"{what}: no fresh camera frame")
            d.log("rejected", request=what, reason="no fresh camera frame")
            return None
        return frame
