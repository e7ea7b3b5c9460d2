"""The rover's camera: the floor as one homography of the world raster, walls above, camera nuisances."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from roverd.sim.settings import SimConfig
from roverd.sim.track import Pose
from roverd.sim.world import World

ImageU8 = npt.NDArray[np.uint8]
Matrix = npt.NDArray[np.float64]

FRAME_W = 640
FRAME_H = 480
# Auto-exposure aims the frame's mean luma at mid-grey (18 % grey is ~118 in sRGB).
AE_TARGET_LUMA = 118.0
AE_GAIN_RANGE = (0.5, 2.0)
# White-balance estimates relax back towards neutral with this factor per frame.
WB_RELAX = 0.9
# Precomputed sensor-noise bank: a frame's noise is a random window of it.
NOISE_PAD = 64


@dataclass(frozen=True, slots=True)
class CameraModel:
    """A pinhole camera on the rover: height, downward tilt, horizontal FOV, offset ahead of centre.

    Pixel coordinates put pixel centres on integers (OpenCV's convention): the principal
    point of a 640 x 480 image is (319.5, 239.5).
    """

    height_m: float = 0.20
    tilt_deg: float = 20.0
    hfov_deg: float = 60.0
    forward_m: float = 0.10
    exposure_s: float = 1.0 / 30.0
    width: int = FRAME_W
    height: int = FRAME_H

    @classmethod
    def from_config(cls, config: SimConfig) -> CameraModel:
        return cls(
            height_m=config.camera_height_m,
            tilt_deg=config.camera_tilt_deg,
            hfov_deg=config.camera_hfov_deg,
            forward_m=config.camera_forward_m,
            exposure_s=config.exposure_s,
        )

    @property
    def focal_px(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def principal(self) -> tuple[float, float]:
        return ((self.width - 1) / 2.0, (self.height - 1) / 2.0)

    @property
    def intrinsics(self) -> Matrix:
        f = self.focal_px
        cx, cy = self.principal
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def pose_matrices(self, pose: Pose) -> tuple[Matrix, Matrix]:
        """Rotation R (world -> camera axes right/down/forward) and the lens position C."""
        c, s = math.cos(pose.heading), math.sin(pose.heading)
        ct, st = math.cos(math.radians(self.tilt_deg)), math.sin(math.radians(self.tilt_deg))
        rotation = np.array(
            [
                [s, -c, 0.0],  # image right
                [-st * c, -st * s, -ct],  # image down
                [ct * c, ct * s, -st],  # optical axis, tilted down
            ]
        )
        centre = np.array([pose.x + self.forward_m * c, pose.y + self.forward_m * s, self.height_m])
        return rotation, centre

    def floor_homography(self, pose: Pose) -> Matrix:
        """The 3x3 map from floor points (x, y, 1) in metres to image pixels."""
        rotation, centre = self.pose_matrices(pose)
        t = -rotation @ centre
        extrinsic = np.column_stack([rotation[:, 0], rotation[:, 1], t])
        return self.intrinsics @ extrinsic

    def project(self, pose: Pose, x: float, y: float, z: float = 0.0) -> tuple[float, float] | None:
        """The pixel (u, v) of the world point (x, y, z), or None when it is behind the lens."""
        rotation, centre = self.pose_matrices(pose)
        pc = rotation @ (np.array([x, y, z]) - centre)
        if pc[2] <= 1e-9:
            return None
        f = self.focal_px
        cx, cy = self.principal
        return (float(cx + f * pc[0] / pc[2]), float(cy + f * pc[1] / pc[2]))

    def row_at_distance(self, distance_m: float) -> float:
        """The image row (centre column) where the floor is `distance_m` ahead of the lens."""
        below = math.atan2(self.height_m, distance_m) - math.radians(self.tilt_deg)
        return self.principal[1] + self.focal_px * math.tan(below)

    def ground_distance(self, row: float) -> float | None:
        """Floor distance ahead of the lens seen at `row` (centre column); None above the horizon."""
        below = math.radians(self.tilt_deg) + math.atan((row - self.principal[1]) / self.focal_px)
        if below <= 0:
            return None
        return self.height_m / math.tan(below)


class Renderer:
    """Renders camera frames of a World from rover poses, with the thesis's camera nuisances.

    Nuisance state (exposure, white balance) carries over from frame to frame like a real
    camera's; `reset()` returns it to a settled camera. `hold()` fixes the exposure gain and the
    white balance as a real camera's lock does (no metering, no jitter, no drift) until
    `release()`; a reset keeps a hold. All randomness comes from the `rng` passed to `render`.
    """

    def __init__(self, world: World, config: SimConfig | None = None) -> None:
        self.world = world
        self.config = config if config is not None else world.config
        self.camera = CameraModel.from_config(self.config)
        cam = self.camera
        self.wall_row = max(0, min(cam.height, math.ceil(cam.row_at_distance(self.config.wall_distance_m))))
        f = cam.focal_px
        cols = np.arange(cam.width, dtype=np.float64) - cam.principal[0]
        pano_w = world.panorama.shape[1]
        self._pano_per_rad = pano_w / (2.0 * math.pi)
        self._pano_offsets = np.round(np.arctan(cols / f) * self._pano_per_rad).astype(np.int64)
        # rows of the wall band: the panorama's bottom at the floor line
        pano_h = world.panorama.shape[0]
        band = self.wall_row
        self._pano_rows = np.clip(np.arange(pano_h - band, pano_h), 0, pano_h - 1)
        self._shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -float(self.wall_row)], [0.0, 0.0, 1.0]])
        noise_rng = np.random.default_rng([world.seed, 0x5E5])
        sigma = self.config.noise_sigma
        bank = np.round(noise_rng.normal(0.0, sigma, (cam.height + NOISE_PAD, cam.width + NOISE_PAD, 3)))
        # split into two saturating uint8 adds: far cheaper than a signed 16-bit add
        self._noise_up = np.clip(bank, 0, 255).astype(np.uint8)
        self._noise_down = np.clip(-bank, 0, 255).astype(np.uint8)
        self._held_gain: float | None = None
        self._held_wb: tuple[float, float] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget exposure and white-balance history (a freshly settled camera); a hold stays."""
        self._log_gain: float | None = None
        self._wb = np.zeros(2)

    def hold(self, gain: float | None, colour_gains: tuple[float, float] | None) -> None:
        """Hold the exposure gain at `gain` and the white balance at the [red, blue]
        `colour_gains` (None: that one stays automatic)."""
        self._held_gain = None if gain is None else float(np.clip(gain, *AE_GAIN_RANGE))
        self._held_wb = None if colour_gains is None else (float(colour_gains[0]), float(colour_gains[1]))

    def release(self) -> None:
        """Back to the automatic exposure and white balance ([sim] auto_exposure, white_balance_drift)."""
        self._held_gain = self._held_wb = None

    @property
    def held(self) -> tuple[float | None, tuple[float, float] | None]:
        """The held gain and [red, blue] gains (None: not held)."""
        return self._held_gain, self._held_wb

    def colour_state(self) -> tuple[float | None, tuple[float, float], bool]:
        """The exposure gain of the last frame (what the automatic exposure settled on, without
        the frame's jitter; None before the first frame it metered), its [red, blue] white
        balance gains, and whether neither moves by itself (held, or its nuisance off)."""
        cfg = self.config
        if self._held_gain is not None:
            gain: float | None = self._held_gain
        elif not cfg.auto_exposure:
            gain = 1.0
        else:
            metered = self._log_gain
            gain = None if metered is None else float(np.clip(math.exp(metered), *AE_GAIN_RANGE))
        if self._held_wb is not None:
            wb = self._held_wb
        elif cfg.white_balance_drift:
            wb = (math.exp(float(self._wb[1])), math.exp(float(self._wb[0])))
        else:
            wb = (1.0, 1.0)
        still = (self._held_gain is not None or not cfg.auto_exposure) and (
            self._held_wb is not None or not cfg.white_balance_drift)
        return gain, wb, still

    def project(self, pose: Pose, x: float, y: float, z: float = 0.0) -> tuple[float, float] | None:
        """The pixel (u, v) of world point (x, y, z) seen from the rover at `pose`."""
        return self.camera.project(pose, x, y, z)

    def render_clean(self, pose: Pose) -> ImageU8:
        """The frame as an ideal camera would see it: geometry only, no nuisance."""
        cam = self.camera
        frame = np.empty((cam.height, cam.width, 3), np.uint8)
        if self.wall_row > 0:
            base = round(pose.heading * self._pano_per_rad)
            cols = (base - self._pano_offsets) % self.world.panorama.shape[1]
            frame[: self.wall_row] = self.world.panorama[self._pano_rows[:, None], cols[None, :]]
        if self.wall_row < cam.height:
            image_from_raster = self._shift @ cam.floor_homography(pose) @ self.world.world_from_raster
            raster_from_image = np.linalg.inv(image_from_raster)
            cv2.warpPerspective(
                self.world.raster,
                raster_from_image,
                (cam.width, cam.height - self.wall_row),
                dst=frame[self.wall_row :],
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REFLECT,
            )
        return frame

    def render(self, pose: Pose, rng: np.random.Generator, yaw_rate: float = 0.0) -> ImageU8:
        """A 640 x 480 BGR uint8 frame from the rover at `pose`, turning at `yaw_rate` rad/s."""
        cfg = self.config
        frame = self.render_clean(pose)
        if cfg.motion_blur and cfg.blur_scale > 0 and yaw_rate != 0.0:
            length = cfg.blur_scale * self.camera.focal_px * abs(yaw_rate) * cfg.exposure_s
            k = round(length)
            if k >= 2:
                frame = np.asarray(cv2.blur(frame, (k, 1)), dtype=np.uint8)
        gains = np.ones(3)
        if self._held_gain is not None:
            gains *= self._held_gain
        elif cfg.auto_exposure:
            b, g, r, _ = cv2.mean(frame[::4, ::4])
            luma = max(1.0, 0.114 * b + 0.587 * g + 0.299 * r)
            target = math.log(AE_TARGET_LUMA / luma)
            if self._log_gain is None:
                self._log_gain = target
            else:
                self._log_gain += cfg.exposure_adapt * (target - self._log_gain)
            log_gain = self._log_gain + cfg.exposure_jitter * float(rng.standard_normal())
            gains *= float(np.clip(math.exp(log_gain), *AE_GAIN_RANGE))
        if self._held_wb is not None:
            gains[0] *= self._held_wb[1]  # blue
            gains[2] *= self._held_wb[0]  # red
        elif cfg.white_balance_drift:
            step = cfg.wb_step * rng.standard_normal(2)
            self._wb = np.clip(WB_RELAX * self._wb + step, -cfg.wb_limit, cfg.wb_limit)
            gains[0] *= math.exp(self._wb[0])
            gains[2] *= math.exp(self._wb[1])
        if not np.allclose(gains, 1.0):
            frame = np.asarray(cv2.transform(frame, np.diag(gains)), dtype=np.uint8)
        if cfg.sensor_noise and cfg.noise_sigma > 0:
            oy, ox = (int(v) for v in rng.integers(0, NOISE_PAD, 2))
            h, w = frame.shape[:2]
            cv2.add(frame, self._noise_up[oy : oy + h, ox : ox + w], dst=frame)
            cv2.subtract(frame, self._noise_down[oy : oy + h, ox : ox + w], dst=frame)
        return frame
