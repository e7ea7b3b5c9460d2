"""Road vision, Algorithm 1 of the thesis: a library of road colour histograms and region probabilities.

The mean of a histogram backprojection over a box equals the box's own colour histogram
dotted with the model histogram, divided by the pixel count. roverd therefore never
backprojects a frame: it bins pixels once and takes dot products (exact; docs/core.md).
Model histograms are quantised to 1/255 exactly as `cv2.calcBackProject` does with a
`hist * 255` model, so the fast path and the as-written reference agree to float rounding.
"""

from __future__ import annotations

import hashlib
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from roverd.core.regions import CELL, clip_boxes
from roverd.core.replaced import Replaced
from roverd.errors import InputError

ColourSpace = Literal["hsv", "bgr", "lab", "ycrcb", "hls", "rgb", "luv", "gray"]
FloatArray = npt.NDArray[np.float32]
ImageArray = npt.NDArray[np.uint8]

# OpenCV conversion codes by name. OpenCV is imported where a frame is converted, not at
# import: an evolution worker, which only sums stored cell histograms, never loads it (~20 MB).
_CONVERSIONS: dict[str, str | None] = {
    "bgr": None,
    "hsv": "COLOR_BGR2HSV",
    "hls": "COLOR_BGR2HLS",
    "lab": "COLOR_BGR2Lab",
    "luv": "COLOR_BGR2Luv",
    "ycrcb": "COLOR_BGR2YCrCb",
    "rgb": "COLOR_BGR2RGB",
    "gray": "COLOR_BGR2GRAY",
}


# How `RoadLibrary.fingerprint` (a case table's fingerprint) is computed; a saved lineage
# records it, and one computed another way is not carried on.
FINGERPRINT_SCHEME = "blake2b-128(repr(spec), float32 histograms)"
PRODUCT_ROWS = 10  # boxes' counts by the road models, at most this many rows a matrix product


@dataclass(frozen=True, slots=True)
class HistogramSpec:
    """Which colour space, channels, bin counts and value ranges a road histogram uses."""

    space: ColourSpace = "hsv"
    channels: tuple[int, ...] = (0, 1)
    bins: tuple[int, ...] = (30, 32)
    ranges: tuple[tuple[int, int], ...] = ((0, 180), (0, 256))

    def __post_init__(self) -> None:
        if self.space not in _CONVERSIONS:
            raise InputError(f"space {self.space!r} unknown: use one of {sorted(_CONVERSIONS)}")
        depth = 1 if self.space == "gray" else 3
        if not 1 <= len(self.channels) <= depth:
            raise InputError(
                f"channels {self.channels}: {self.space} has {depth} channel(s), pick 1..{depth}"
            )
        if len(set(self.channels)) != len(self.channels) or any(not 0 <= c < depth for c in self.channels):
            raise InputError(f"channels {self.channels}: each must be distinct and in 0..{depth - 1}")
        if len(self.bins) != len(self.channels) or len(self.ranges) != len(self.channels):
            raise InputError(
                f"bins {self.bins} and ranges {self.ranges} need one entry per channel {self.channels}"
            )
        if any(not 1 <= b <= 256 for b in self.bins):
            raise InputError(f"bins {self.bins}: each bin count must be in 1..256")
        if any(not 0 <= lo < hi <= 256 for lo, hi in self.ranges):
            raise InputError(f"ranges {self.ranges}: each must be (lo, hi) with 0 <= lo < hi <= 256")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HistogramSpec:
        """Build from a config section or JSON object (lists become tuples)."""
        return cls(
            space=data.get("space", "hsv"),
            channels=tuple(int(c) for c in data.get("channels", (0, 1))),
            bins=tuple(int(b) for b in data.get("bins", (30, 32))),
            ranges=tuple((int(lo), int(hi)) for lo, hi in data.get("ranges", ((0, 180), (0, 256)))),
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "space": self.space,
            "channels": list(self.channels),
            "bins": list(self.bins),
            "ranges": [list(r) for r in self.ranges],
        }

    @property
    def total_bins(self) -> int:
        """Number of bins of the joint histogram."""
        return int(np.prod(self.bins))

    @property
    def flat_ranges(self) -> list[int]:
        """Ranges as OpenCV wants them: `[lo0, hi0, lo1, hi1, ...]`."""
        return [v for r in self.ranges for v in r]

    def convert(self, image_bgr: ImageArray) -> ImageArray:
        """The image in this spec's colour space, always H x W x C."""
        import cv2

        code = _CONVERSIONS[self.space]
        out = image_bgr if code is None else cv2.cvtColor(image_bgr, getattr(cv2, code))
        return np.asarray(out[:, :, None] if out.ndim == 2 else out, dtype=np.uint8)

    def histogram(self, image_bgr: ImageArray) -> FloatArray:
        """Pixel counts per bin of a BGR image, shape `bins`."""
        return self.histogram_of_converted(self.convert(image_bgr))

    def histogram_of_converted(self, converted: ImageArray) -> FloatArray:
        """Pixel counts per bin of an image already in this spec's space (`convert`), shape `bins`."""
        import cv2

        hist = cv2.calcHist([converted], list(self.channels), None, list(self.bins), self.flat_ranges)
        return hist.reshape(self.bins).astype(np.float32)

    def bin_lut(self) -> npt.NDArray[np.int64]:
        """Per channel, a 256-entry table from pixel value to flat-bin contribution.

        Values outside a channel's range map to `total_bins` or more, so the summed
        index of such a pixel is at least `total_bins` (the "no bin" slot). The bin of a
        value is OpenCV's for uniform bins, computed as OpenCV computes it.
        """
        strides = np.cumprod((1, *self.bins[::-1]))[:-1][::-1]
        lut = np.empty((len(self.channels), 256), dtype=np.int64)
        values = np.arange(256, dtype=np.float64)
        for i, ((lo, hi), nbins, stride) in enumerate(zip(self.ranges, self.bins, strides, strict=True)):
            # OpenCV's calcHistLookupTables_8u: floor(v * t - t * lo) with t = bins / (hi - lo),
            # in double precision, clamped to the bins; the rounding at bin edges is its own.
            t = nbins / (float(hi) - float(lo))
            idx = np.clip(np.floor(values * t + (-t * lo)).astype(np.int64), 0, nbins - 1)
            valid = (values >= lo) & (values < hi)
            lut[i] = np.where(valid, idx * stride, self.total_bins)
        return lut

    def cell_histograms(self, image_bgr: ImageArray, name: str = "frame_bgr") -> npt.NDArray[np.uint16]:
        """Pixel counts per bin of every 20 px cell: (rows, cols, total_bins) uint16.

        Everything Algorithm 1 needs of a frame for boxes on the grid, whatever the road
        library: a box's histogram is the sum of its cells'. Exactly `histogram` of each cell.
        """
        h, w = image_bgr.shape[:2]
        if h % CELL or w % CELL:
            raise InputError(f"{name}: size {w}x{h} is not a multiple of the {CELL} px grid")
        rows, cols = h // CELL, w // CELL
        total = self.total_bins
        cell_of = (np.arange(h)[:, None] // CELL) * cols + np.arange(w)[None, :] // CELL
        flat = cell_of * (total + 1) + self.bin_index(image_bgr)  # "no bin" pixels go to slot `total`
        counts = np.bincount(flat.ravel(), minlength=rows * cols * (total + 1))
        return counts.reshape(rows, cols, total + 1)[:, :, :total].astype(np.uint16)

    def bin_index(self, image_bgr: ImageArray) -> npt.NDArray[np.int64]:
        """Flat bin index of every pixel (H x W); `total_bins` for pixels outside the ranges."""
        converted = self.convert(image_bgr)
        lut = self.bin_lut()
        index = np.zeros(converted.shape[:2], dtype=np.int64)
        for i, channel in enumerate(self.channels):
            index += lut[i][converted[:, :, channel]]
        return np.minimum(index, self.total_bins)


def check_frame(frame: object, name: str = "frame_bgr") -> ImageArray:
    """The frame, if it is an H x W x 3 uint8 BGR numpy image; InputError naming what is not."""
    if not isinstance(frame, np.ndarray):
        raise InputError(f"{name}: expected a numpy array, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise InputError(f"{name}: expected dtype uint8 (a BGR camera image), got {frame.dtype}")
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.shape[0] < 1 or frame.shape[1] < 1:
        raise InputError(f"{name}: expected shape (H, W, 3) BGR, got {frame.shape}")
    return frame


def sample_box(height: int, width: int, patch: int = 50) -> tuple[int, int, int, int]:
    """The `patch` x `patch` box at the bottom centre of a frame: `x0, y0, x1, y1`."""
    if patch > height or patch > width:
        raise InputError(f"patch {patch} px does not fit a {width}x{height} frame")
    x0 = (width - patch) // 2
    return x0, height - patch, x0 + patch, height


def quantise_model(histogram: FloatArray) -> FloatArray:
    """The model as backprojection sees it: round(255 * h) / 255, saturated to [0, 1]."""
    quantised: FloatArray = (np.clip(np.rint(histogram * 255.0), 0, 255) / 255.0).astype(np.float32)
    return quantised


@dataclass
class RoadLibrary:
    """A bounded library of max-normalised road colour histograms (oldest goes when full).

    Each histogram keeps when it was sampled (None: restored), so `undo_since` removes the
    ones of the last seconds and brings back the ones they replaced (`Replaced`)."""

    spec: HistogramSpec = field(default_factory=HistogramSpec)
    capacity: int = 30
    _hists: deque[FloatArray] = field(init=False, repr=False)
    _times: deque[float | None] = field(init=False, repr=False)
    _version: int = field(init=False, default=0, repr=False)
    _replaced: Replaced[tuple[FloatArray, float | None]] = field(init=False, default_factory=Replaced,
                                                                 repr=False)
    _models: tuple[int, FloatArray] | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        if self.capacity < 1:
            raise InputError(f"capacity {self.capacity}: a road library holds at least 1 histogram")
        self._hists = deque(maxlen=self.capacity)
        self._times = deque(maxlen=self.capacity)

    @classmethod
    def from_histograms(
        cls, spec: HistogramSpec, histograms: npt.ArrayLike, capacity: int = 30
    ) -> RoadLibrary:
        """A library holding the given (k, *bins) histograms (the newest `capacity`)."""
        hists = np.asarray(histograms, dtype=np.float32)
        if hists.ndim != 1 + len(spec.bins) or tuple(hists.shape[1:]) != spec.bins:
            raise InputError(f"histograms: expected shape (k, {spec.bins}), got {hists.shape}")
        if not np.all(np.isfinite(hists)) or np.any(hists < 0) or np.any(hists > 1):
            raise InputError("histograms: values must be finite and in [0, 1] (max-normalised)")
        library = cls(spec, capacity)
        for h in hists:
            library._hists.append(h.copy())
            library._times.append(None)
        library._version += 1
        return library

    def __len__(self) -> int:
        return len(self._hists)

    def copy(self) -> RoadLibrary:
        """An independent library with the same histograms."""
        return RoadLibrary.from_histograms(self.spec, self.histograms, self.capacity)

    @property
    def version(self) -> int:
        """Increases with every change; lets caches know when to recompute."""
        return self._version

    def fingerprint(self) -> str:
        """A digest of the spec and histograms: equal digests, equal region values
        (`FINGERPRINT_SCHEME` names how it is computed)."""
        digest = hashlib.blake2b(repr(self.spec).encode(), digest_size=16)
        digest.update(self.histograms.tobytes())
        return digest.hexdigest()

    @property
    def histograms(self) -> FloatArray:
        """All histograms, oldest first: (k, *bins) float32."""
        if not self._hists:
            return np.zeros((0, *self.spec.bins), dtype=np.float32)
        return np.stack(list(self._hists))

    def models(self) -> FloatArray:
        """Quantised models flattened to (k, total_bins): what backprojection would use.

        Read-only, and kept until the library changes (`version`): every decision asks for them,
        and stacking and quantising 30 histograms took 0.1 ms of a decision's 0.6."""
        self._require_samples()
        if self._models is None or self._models[0] != self._version:
            models = quantise_model(self.histograms.reshape(len(self), -1))
            models.flags.writeable = False
            self._models = (self._version, models)
        return self._models[1]

    def add_sample(self, frame_bgr: ImageArray, patch: int = 50) -> FloatArray:
        """Sample the road patch at the bottom centre of a frame; returns its histogram."""
        return self.add_histogram(self.sample_histogram(frame_bgr, patch))

    def sample_histogram(self, frame_bgr: ImageArray, patch: int = 50) -> FloatArray:
        """The road sample `add_sample` would add, without adding it (pure: any thread)."""
        frame = check_frame(frame_bgr)
        x0, y0, x1, y1 = sample_box(frame.shape[0], frame.shape[1], patch)
        return self.patch_histogram(frame[y0:y1, x0:x1])

    def patch_histogram(self, patch_bgr: ImageArray) -> FloatArray:
        """The max-normalised histogram of any BGR patch (pure: any thread)."""
        patch = check_frame(patch_bgr, "patch_bgr")
        hist = self.spec.histogram(patch)
        peak = float(hist.max())
        if peak <= 0:
            raise InputError("patch_bgr: no pixel of the patch falls inside the histogram ranges")
        return (hist / peak).astype(np.float32)

    def add_patch(self, patch_bgr: ImageArray) -> FloatArray:
        """Add the max-normalised histogram of any BGR patch; returns it."""
        return self.add_histogram(self.patch_histogram(patch_bgr))

    def add_histogram(self, histogram: FloatArray, at: float | None = None) -> FloatArray:
        """Add a max-normalised histogram of this library's spec (from `sample_histogram`),
        sampled at `at` (what `undo_since` looks at)."""
        hist = np.asarray(histogram, dtype=np.float32)
        if hist.shape != self.spec.bins or not np.isfinite(hist).all() or hist.min() < 0 or hist.max() != 1:
            raise InputError(f"histogram: expected a max-normalised {self.spec.bins} histogram")
        if len(self._hists) == self.capacity:
            self._replaced.record(at, self._times[0], (self._hists[0], self._times[0]))
        self._hists.append(hist)
        self._times.append(at)
        self._version += 1
        return hist

    def drop_newest(self, n: int) -> int:
        """Remove the `n` newest histograms; how many went."""
        dropped = 0
        while self._hists and dropped < n:
            self._hists.pop()
            self._times.pop()
            dropped += 1
        if dropped:
            self._version += 1
        return dropped

    def undo_since(self, t: float) -> tuple[int, int]:
        """Remove the histograms sampled at `t` or later and bring back the ones they
        replaced; (removed, brought back). A full library ends as it was at `t`."""
        newest = 0
        while newest < len(self._times) and (at := self._times[-1 - newest]) is not None and at >= t:
            newest += 1
        dropped = self.drop_newest(newest)
        back = self._replaced.take_since(t)
        room = self.capacity - len(self._hists)  # (all of them, but for a clock that went back)
        back = back[len(back) - room:] if room else []
        for hist, at in reversed(back):
            self._hists.appendleft(hist)
            self._times.appendleft(at)
        if back:
            self._version += 1
        return dropped, len(back)

    def clear(self) -> int:
        """Remove every histogram; how many there were."""
        count = len(self._hists)
        self._replaced.clear()
        self._times.clear()
        self._hists.clear()
        if count:
            self._version += 1
        return count

    def _require_samples(self) -> None:
        if not self._hists:
            raise InputError("road library is empty: sample the road in Train Vision mode first")

    def region_probabilities(self, frame_bgr: ImageArray, boxes: npt.ArrayLike,
                             models: FloatArray | None = None) -> FloatArray:
        """For each box, the max over road histograms of the mean road probability inside it;
        `models`: `self.models()`, when the caller keeps them."""
        frame = check_frame(frame_bgr)
        clipped = clip_boxes(boxes, frame.shape[1], frame.shape[0])
        counts = np.empty((len(clipped), self.spec.total_bins), dtype=np.float32)
        areas = ((clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])).astype(np.float32)
        left, top = int(clipped[:, 0].min()), int(clipped[:, 1].min())
        right, bottom = int(clipped[:, 2].max()), int(clipped[:, 3].max())
        if (right - left) * (bottom - top) < float(areas.sum()):
            # boxes that overlap (variable regions, a crowd's boxes, the static tiles' whole
            # frame): their bounding box converted once, not each pixel once per box; the same counts
            converted = self.spec.convert(frame[top:bottom, left:right])
            for i, (x0, y0, x1, y1) in enumerate(clipped):
                region = converted[y0 - top:y1 - top, x0 - left:x1 - left]
                counts[i] = self.spec.histogram_of_converted(region).ravel()
        else:
            for i, (x0, y0, x1, y1) in enumerate(clipped):
                counts[i] = self.spec.histogram(frame[y0:y1, x0:x1]).ravel()
        by_bin = (self.models() if models is None else models).T
        # at most PRODUCT_ROWS rows a product: a larger one (static32's 32) is handed to a threaded
        # BLAS, whose threads wait for busy cores (measured on 2 cores, one busy: 12.7 ms, not 0.08)
        scores = np.concatenate([counts[i:i + PRODUCT_ROWS] @ by_bin
                                 for i in range(0, len(counts), PRODUCT_ROWS)])
        return np.asarray((scores / areas[:, None]).max(axis=1), dtype=np.float32)

    def cell_integrals(self, frames_bgr: list[ImageArray]) -> FloatArray:
        """Per frame, the integral image over 20 px cells of each model's summed road probability.

        Shape (F, rows + 1, cols + 1, k) float32. The summed probability of any grid-aligned
        box is then four lookups; divided by the pixel count it is Algorithm 1's region value.
        """
        cells = [self.spec.cell_histograms(check_frame(raw, f"frames_bgr[{j}]"), f"frames_bgr[{j}]")
                 for j, raw in enumerate(frames_bgr)]
        return self.integrals_from_cells(cells)

    def integrals_from_cells(self, cells: Sequence[npt.NDArray[np.uint16]]) -> FloatArray:
        """`cell_integrals` of frames given by their cell histograms (`HistogramSpec.cell_histograms`)."""
        models = self.models()
        out: list[FloatArray] = []
        for j, hist in enumerate(cells):
            if hist.ndim != 3 or hist.shape[2] != self.spec.total_bins:
                raise InputError(
                    f"cells[{j}]: expected (rows, cols, {self.spec.total_bins}) for {self.spec}, "
                    f"got {hist.shape}"
                )
            rows, cols = hist.shape[:2]
            sums = (hist.reshape(rows * cols, -1).astype(np.float32) @ models.T).reshape(rows, cols, -1)
            integral = np.zeros((rows + 1, cols + 1, sums.shape[2]), dtype=np.float64)
            integral[1:, 1:] = sums.cumsum(axis=0, dtype=np.float64).cumsum(axis=1)
            out.append(integral.astype(np.float32))
        return np.stack(out) if out else np.zeros((0, 1, 1, len(self)), np.float32)


def region_probabilities_as_written(
    library: RoadLibrary, frame_bgr: ImageArray, boxes: npt.ArrayLike
) -> FloatArray:
    """Algorithm 1 as the thesis wrote it: backproject every histogram over the whole frame.

    The reference for tests and the baseline for `roverd bench`. For 3-channel specs
    OpenCV's Python binding misreads a 3-D histogram, so the backprojection is the
    per-pixel bin lookup `round(255 * hist[bin(pixel)])` instead.
    """
    import cv2

    frame = check_frame(frame_bgr)
    clipped = clip_boxes(boxes, frame.shape[1], frame.shape[0])
    library._require_samples()
    spec = library.spec
    converted = spec.convert(frame)
    best = np.zeros(len(clipped), dtype=np.float32)
    bins = spec.bin_index(frame) if len(spec.channels) == 3 else None
    for hist in library.histograms:
        if bins is None:
            backprojection = cv2.calcBackProject(
                [converted], list(spec.channels), hist * 255.0, spec.flat_ranges, 1
            )
        else:
            lut = np.append(np.clip(np.rint(hist.ravel() * 255.0), 0, 255), 0).astype(np.uint8)
            backprojection = lut[bins]
        for i, (x0, y0, x1, y1) in enumerate(clipped):
            value = float(backprojection[y0:y1, x0:x1].mean()) / 255.0
            best[i] = max(best[i], value)
    return best
