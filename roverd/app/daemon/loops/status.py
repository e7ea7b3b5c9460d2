"""The status loop: the status every remote shows, sd_notify STATUS and WATCHDOG, liveness beats."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from roverd.app.daemon.loops.camera_watch import CameraWatch
from roverd.app.daemon.loops.control import ControlLoop
from roverd.app.daemon.loops.safety import SafetyLoop
from roverd.app.daemon.sdnotify import Notifier
from roverd.app.daemon.shared import Beat, Daemon


class StatusLoop:
    """Every `runtime.status_interval_s`: publish the status, tell systemd, beat the control loop.

    The WATCHDOG ping goes out only while `healthy()` says the loops are alive, so systemd
    restarts a daemon whose control loop hangs. `faults()` are shown beside the mode
    machine's, which block driving, without blocking it (the saver's `state` fault).
    """

    def __init__(
        self, daemon: Daemon, notifier: Notifier, control: ControlLoop, camera: CameraWatch,
        safety: SafetyLoop, healthy: Callable[[], bool],
        faults: Callable[[], dict[str, str]] = dict,
        stamp: Callable[[], int] | None = None,
    ) -> None:
        self.daemon = daemon
        self.faults = faults
        self.stamp = stamp
        """The remote hub's `status_published`: each status's `seq`, which pages acknowledge."""
        self.notifier = notifier
        self.control = control
        self.camera = camera
        self.safety = safety
        self.healthy = healthy
        self._last_text = ""
        self._stops_reported = 0

    def status(self) -> dict[str, object]:
        """The status dict published to the remotes (docs/remote.md describes its keys)."""
        from roverd.core.vision import sample_box

        d = self.daemon
        s, m = d.state, d.machine
        supervisor = self.control.learning.supervisor
        camera, health = d.devices.camera, d.devices.link.health
        frame = camera.latest()
        h, w = frame.size if frame is not None else (480, 640)
        counts, coached = s.cases.counts, s.cases.coached_counts
        boxes = d.devices.boxes
        colours = camera.colour_settings()
        motors = self.control.motors
        last = motors.last_step
        return {
            **({"ble": boxes.status()} if boxes is not None else {}),
            "mode": m.mode.value,
            "estop": m.estop,
            "road": len(s.library),
            "road_capacity": s.library.capacity,
            "cases": {"F": counts[0], "L": counts[1], "R": counts[2]},
            "cases_capacity": s.cases.per_command,
            "cases_min": s.cases.min_per_command,
            # the page's case review: what is stored, kept from evolution, and when it changed
            "cases_stored": len(s.cases),
            "cases_excluded": len(s.cases.excluded_serials),
            "cases_version": s.cases.version,
            "controller": s.controller is not None,
            "coaching": {
                "enabled": m.coaching,
                # presses (each a change of the command a person held) and the coached cases
                # the store keeps (a held press stores a case per step; a full store replaces)
                "interventions": m.interventions,
                "kept": sum(coached),
                "corrections": s.cases.corrections,
                "approvals": s.cases.coached_of("approval"),
                "asked": s.cases.coached_of("asked"),  # cases from the rover's questions
                "coached": {"F": coached[0], "L": coached[1], "R": coached[2]},
                **self.control.presses.status(d.clock.now()),
            },
            "labels": self._labels(),
            "evolution": {**supervisor.progress.as_status(), "error": supervisor.last_error},
            "decision": s.decision.letter if s.decision is not None else None,
            "decision_wait_ms": self.control.decision_wait_ms,
            **self.control.asking.status(),  # confidence, question, questions
            "outputs": list(s.outputs),
            "link": {"connected": health.connected, "detail": health.detail},
            "camera": {"fps": round(float(camera.fps), 1), "stale": self.camera.stale,
                       "colours": colours.to_dict() if colours is not None else None},
            "road_colours": s.road_camera.to_dict() if s.road_camera is not None else None,
            "colour_warning": self.control.colours.warning(),
            "regions": s.controller.boxes.tolist() if s.controller is not None else [],
            "sample_box": list(sample_box(h, w, d.config.vision.patch)),
            "faults": {**m.faults, **self.faults()},
            "loop_lag_ms": self.safety.loop_lag_ms(),
            "notice": s.notice,
            "notice_seq": s.notice_seq,
            "routine": s.routine,
            "restore_warning": s.restore_warning,
            # the newest step the motors began (a remote, or a person model, sees steps begin
            # without tapping the motor link): how many, its command, its time on the loop clock
            "step": {"begun": motors.steps_begun, "command": last[0] if last else None,
                     "at": round(last[1], 3) if last else None},
        }

    def _labels(self) -> dict[str, object]:
        """What the press lag did with the presses and steps (roverd.core.labels): the presses
        that stored no case by reason and the latest in words; the teaching steps dropped by
        reason and relabelled; the cases the store refused. Totals since the daemon started:
        the page shows them until the person has seen them."""
        labels = self.daemon.machine.labels
        return {
            "presses_untaught": dict(labels.untaught),
            "presses_untaught_total": sum(labels.untaught.values()),
            "latest_untaught": self.control.untaught_text,
            "steps_dropped": dict(labels.dropped),
            "steps_relabelled": labels.relabelled,
            "cases_refused": self.control.cases_refused,
        }

    def text(self) -> str:
        """The one-line STATUS systemd shows."""
        d = self.daemon
        road = len(d.state.library)
        f, left, right = d.state.cases.counts
        progress = self.control.learning.supervisor.progress
        text = f"mode={d.machine.mode.value} road={road}/{d.state.library.capacity} cases={f}/{left}/{right}"
        if progress.running or progress.generation:
            text += f" generation={progress.generation}"
        faults = {**d.machine.faults, **self.faults()}
        if faults:
            text += " faults=" + ",".join(sorted(faults))
        return text

    def _report_repeated_stops(self) -> None:
        """One line per burst of STOPs that found the e-stop latched (they did nothing)."""
        d = self.daemon
        count = d.machine.repeated_stops + self.control.motors.coalesced_stops
        if count != self._stops_reported:
            d.log("stop_repeated", count=count - self._stops_reported, total=count)
            self._stops_reported = count

    async def run(self) -> None:
        """Publish until cancelled."""
        d = self.daemon
        interval = d.config.runtime.status_interval_s
        d.beat("control")
        while True:
            self._report_repeated_stops()
            d.events.put_nowait(Beat(d.clock.now()))
            status = self.status()
            if self.stamp is not None:
                status["seq"] = self.stamp()
            for remote in d.devices.remotes:
                remote.publish_status(status)
            text = self.text()
            if text != self._last_text:
                self._last_text = text
                self.notifier.status(text)
            if self.healthy():
                self.notifier.watchdog()
            await asyncio.sleep(interval)
