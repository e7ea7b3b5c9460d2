"""The room seen from above: sky-blue felt track on a vinyl-tile floor under fluorescent lights."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from roverd.sim.settings import SimConfig
from roverd.sim.track import Track

ImageU8 = npt.NDArray[np.uint8]
Matrix = npt.NDArray[np.float64]

# Colours are BGR as a phone camera renders them under ~500 lux office fluorescent light.
FELT_BGR = (205.0, 160.0, 95.0)  # sky-blue felt: hue ~205 deg, saturation ~55 %
FLOOR_BGR = (150.0, 164.0, 176.0)  # beige-grey vinyl composition tile
SEAM_DARKEN = 0.80  # tile joints collect dirt: about 20 % darker
TILE_M = 0.305  # 12-inch floor tiles, the common size in US university buildings
TILE_SHADE = 0.05  # tile-to-tile brightness spread (different production lots)
FLOOR_MOTTLE = 9.0  # grey levels of the speckle printed into vinyl tiles
FELT_FIBRE = 4.0  # grey levels of felt fibre texture
WALL_BGR = (196.0, 202.0, 206.0)  # off-white painted wall
SKIRTING_BGR = (70.0, 72.0, 76.0)  # dark rubber skirting board


class World:
    """The floor of the room as one top-down raster, plus the wall panorama around it.

    `raster` is BGR uint8, row 0 at the far +y edge; `world_from_raster` maps raster pixel
    coordinates (col, row, 1) to floor metres (x, y, 1). Everything random comes from `seed`.
    """

    def __init__(self, track: Track, config: SimConfig | None = None, seed: int | None = None) -> None:
        self.track = track
        self.config = config if config is not None else SimConfig()
        self.seed = self.config.seed if seed is None else seed
        rng = np.random.default_rng(self.seed)
        res = self.config.raster_m_per_px
        xmin, ymin, xmax, ymax = track.bounds(self.config.floor_margin_m)
        self.m_per_px = res
        self.width = math.ceil((xmax - xmin) / res)
        self.height = math.ceil((ymax - ymin) / res)
        self.origin = (xmin, ymax)
        self.world_from_raster: Matrix = np.array(
            [[res, 0.0, xmin + 0.5 * res], [0.0, -res, ymax - 0.5 * res], [0.0, 0.0, 1.0]]
        )
        self.raster_from_world: Matrix = np.linalg.inv(self.world_from_raster).astype(np.float64)
        illumination = self._illumination(rng)
        # min/max illuminance on the floor (office lighting codes ask for >= 0.6)
        self.light_uniformity = float(illumination.min() / illumination.max())
        self.raster = self._paint(rng, illumination)
        self.panorama = _panorama(rng)

    def to_raster(self, x: float, y: float) -> tuple[float, float]:
        """Raster (col, row) of the floor point (x, y)."""
        col, row, _ = self.raster_from_world @ np.array([x, y, 1.0])
        return float(col), float(row)

    def _grid(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        cols = np.arange(self.width, dtype=np.float32)
        rows = np.arange(self.height, dtype=np.float32)
        xs = self.origin[0] + (cols + 0.5) * self.m_per_px
        ys = self.origin[1] - (rows + 0.5) * self.m_per_px
        return xs.astype(np.float32), ys.astype(np.float32)

    def _illumination(self, rng: np.random.Generator) -> npt.NDArray[np.float32]:
        """Relative illuminance: ambient 1 plus a Gaussian pool under each ceiling fixture."""
        cfg = self.config
        xs, ys = self._grid()
        sx, sy = cfg.light_spacing_m
        ox, oy = rng.uniform(0, sx), rng.uniform(0, sy)
        lights_x = np.arange(xs.min() - sx + ox, xs.max() + sx, sx)
        lights_y = np.arange(ys.min() - sy + oy, ys.max() + sy, sy)
        sigma2 = 2.0 * cfg.hotspot_radius_m**2
        gx = np.exp(-((xs[None, :] - lights_x[:, None]) ** 2) / sigma2).astype(np.float32)
        gy = np.exp(-((ys[:, None] - lights_y[None, :]) ** 2) / sigma2).astype(np.float32)
        # fixtures age differently: tubes differ by up to ~20 % in output
        strength = cfg.hotspot_gain * rng.uniform(0.8, 1.0, (len(lights_y), len(lights_x)))
        # a grid of separable Gaussian pools is one matrix product
        light = 1.0 + gy @ strength.astype(np.float32) @ gx
        normalised: npt.NDArray[np.float32] = (light / float(light.mean())).astype(np.float32)
        return normalised

    def _paint(self, rng: np.random.Generator, illumination: npt.NDArray[np.float32]) -> ImageU8:
        h, w = self.height, self.width
        xs, ys = self._grid()
        # floor: tiles with per-tile shade, darker joints and printed speckle
        tile_x = np.floor(xs / TILE_M).astype(np.int64)
        tile_y = np.floor(ys / TILE_M).astype(np.int64)
        tx0, ty0 = tile_x.min(), tile_y.min()
        shades = 1.0 + TILE_SHADE * rng.standard_normal(
            (int(tile_y.max() - ty0 + 1), int(tile_x.max() - tx0 + 1))
        )
        seam_frac = max(1, round(0.003 / self.m_per_px)) * self.m_per_px / TILE_M
        seam_x = np.where(xs / TILE_M - tile_x < seam_frac, SEAM_DARKEN, 1.0)
        seam_y = np.where(ys / TILE_M - tile_y < seam_frac, SEAM_DARKEN, 1.0)
        factor = shades.astype(np.float32)[(tile_y - ty0)[:, None], (tile_x - tx0)[None, :]]
        factor *= np.minimum(seam_y[:, None], seam_x[None, :]).astype(np.float32)
        floor = factor[:, :, None] * np.array(FLOOR_BGR, np.float32)
        floor += _mottle(rng, h, w, FLOOR_MOTTLE)[:, :, None]
        # felt: the band within half the width of the centreline, anti-aliased at the edge
        centre = np.full((h, w), 255, np.uint8)
        a, b = self.track.segments()
        for p, q in zip(a, b, strict=True):
            c0, r0 = self.to_raster(float(p[0]), float(p[1]))
            c1, r1 = self.to_raster(float(q[0]), float(q[1]))
            cv2.line(centre, (round(c0), round(r0)), (round(c1), round(r1)), 0, 1, cv2.LINE_8)
        dist = cv2.distanceTransform(centre, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        half_px = self.track.half_width / self.m_per_px
        alpha = np.clip(np.float32(half_px + 0.5) - dist, 0.0, 1.0)
        fibre = _mottle(rng, h, w, FELT_FIBRE, coarse=False)
        felt_minus_floor = np.array(FELT_BGR, np.float32) + fibre[:, :, None] - floor
        floor += felt_minus_floor * alpha[:, :, None]
        floor *= illumination[:, :, None]
        image: ImageU8 = np.clip(floor, 0, 255).astype(np.uint8)
        return image


def _mottle(
    rng: np.random.Generator, h: int, w: int, amplitude: float, coarse: bool = True
) -> npt.NDArray[np.float32]:
    """Zero-mean texture: pixel speckle plus (optionally) blotches a few centimetres across."""
    fine = rng.standard_normal((h, w), dtype=np.float32) * np.float32(amplitude * 0.6)
    if not coarse:
        return fine
    small = rng.standard_normal((max(2, h // 8), max(2, w // 8)), dtype=np.float32)
    blotch = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * np.float32(amplitude * 0.8)
    return fine + blotch


def _panorama(rng: np.random.Generator, height: int = 240, width: int = 3600) -> ImageU8:
    """The walls all around, as a cylinder: `width` columns cover 360 degrees of azimuth.

    Row `height - 1` is at the floor line; the rendered band is cut from its bottom rows.
    """
    pano = np.empty((height, width, 3), np.float32)
    pano[:] = np.array(WALL_BGR, np.float32)
    # light falls off down the wall from the ceiling fixtures
    pano *= np.linspace(1.05, 0.85, height, dtype=np.float32)[:, None, None]
    x = 0
    while x < width:
        span = int(rng.integers(60, 360))
        if rng.random() < 0.45:
            kind = rng.integers(0, 3)
            colours = (
                (60.0, 85.0, 120.0),  # wooden door or desk
                (120.0, 120.0, 125.0),  # grey filing cabinet
                (45.0, 45.0, 50.0),  # dark equipment rack
            )
            top = int(rng.integers(height // 4, height - 30))
            colour = np.array(colours[int(kind)], np.float32) * rng.uniform(0.85, 1.15)
            pano[top:, x : x + span] = colour
        x += span + int(rng.integers(20, 200))
    pano[-8:, :] = np.array(SKIRTING_BGR, np.float32)
    pano += rng.standard_normal((height, width, 1)).astype(np.float32) * 2.0
    return np.clip(pano, 0, 255).astype(np.uint8)
