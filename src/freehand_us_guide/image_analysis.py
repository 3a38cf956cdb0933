"""Per-pixel classification of a B-mode image into voxel states (thesis §4.2, §5.1.5), made
independent of one scanner's grey levels (docs/image_analysis.md).

Every threshold is relative to the frame's own statistics, measured on the local mean inside
the region that carries data: its noise floor (1st percentile) and bright level (99th
percentile), and its tissue level (median of the pixels with signal). The frame is first
averaged down to about ``analysis_spacing`` per pixel, so windows in metres mean the same on
every scanner and an 820 × 616 frame costs what a 459 × 394 one does.

- pixels outside the region (zero padding, a sector's corners, a clip rectangle) are UNKNOWN;
- obstacle (Fig. 4-5): a bright ridge with an acoustic shadow beneath it. Scanning a column from
  the top, the shadow starts at the first pixel from which a run of ``shadow_length`` and the
  whole rest of the column stay dark (the energy is gone, nothing comes back), provided a ridge
  brighter than the obstacle level lies at most ``obstacle_max_thickness`` above it. The
  obstacle is the ridge from its crest down to the shadow (its echo and ring-down), so it lies
  on the surface, not in the tissue above it; everything below is *shadow* (UNKNOWN);
- signal lost: below a column's last pixel with signal the beam returned nothing: shadow too.
  Anechoic fluid (water, a vessel, a cyst) has echoes again below it, so it stays known;
- inclusion: the maximum over a small window and the mean over a larger one are both well above
  the tissue level, over at least ``inclusion_min_thickness`` along the beam: a thin planar
  reflector (a container floor, a tank bottom) is not an inclusion;
- background: everything else that carries data;
- blurred: an inclusion boundary met by the beam at grazing incidence (thesis §4.4);
- weak: known, but the local signal is under the signal level (a dark pocket the beam crossed).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from . import voxel_state
from .geometry import ImageGeometry
from .validation import check_range


@dataclass(frozen=True)
class AnalysisConfig:
    analysis_spacing: float = 1.5e-4       # m, frames are averaged down to about this pixel size
    signal_window: float = 1.35e-3         # m, box for the local mean (statistics, signal, shadow)
    signal_level: float = 0.22             # signal: local mean above floor + this × (tissue − floor)
    shadow_level: float = 0.25             # shadow: local mean at most floor + this × (tissue − floor)
    shadow_length: float = 0.004           # m, a shadow's first dark run is at least this long
    shadow_rest: float = 0.5               # and the rest of the column under floor + this × (tissue − floor)
    shadow_echoes: float = 0.15            # but for this share of its rows (reverberation, side lobes)
    obstacle_level: float = 0.4            # ridge crest at least floor + this × (bright − floor)
    obstacle_min_thickness: float = 4.0e-4  # m, the shadow starts at least this far below the crest
    obstacle_max_thickness: float = 0.006   # m, and at most this far (the echo's ring-down)
    obstacle_max_depth: float = 0.08       # m, crests deeper than this are not looked for
    obstacle_min_width: float = 6.0e-4     # m, narrower ridges are speckle
    inclusion_contrast: float = 2.4        # window maximum above this × tissue level (thesis: 60 on 25)
    inclusion_window: float = 7.5e-4       # m (5 pixels of 0.15 mm, thesis §5.1.5)
    inclusion_mean_contrast: float = 1.8   # and the local mean above this × tissue level (0: off)
    inclusion_mean_window: float = 2.25e-3  # m
    inclusion_min_thickness: float = 4.0e-3  # m along the beam; thinner bright layers are interfaces
    grazing_angle: float = 1.0472          # rad (60°): boundaries met more obliquely are blurred
    near_field: float = 0.006              # m under the skin where tissue is in view, not in a shadow
    contact_min_mean: float = 1.0          # grey; a frame darker than this has no acoustic coupling

    def validate(self) -> None:
        check_range("analysis/analysis_spacing", self.analysis_spacing, 1e-5, 2e-3)
        check_range("analysis/signal_window", self.signal_window, 1e-4, 0.01)
        check_range("analysis/signal_level", self.signal_level, 0.0, 0.5)
        check_range("analysis/shadow_level", self.shadow_level, self.signal_level, 0.5)
        check_range("analysis/shadow_length", self.shadow_length, 1e-4, 0.1)
        check_range("analysis/shadow_rest", self.shadow_rest, self.shadow_level, 1.0)
        check_range("analysis/shadow_echoes", self.shadow_echoes, 0.0, 0.5)
        check_range("analysis/obstacle_level", self.obstacle_level, 0.0, 1.0)
        check_range("analysis/obstacle_min_thickness", self.obstacle_min_thickness, 0.0, 0.02)
        check_range("analysis/obstacle_max_thickness", self.obstacle_max_thickness, self.obstacle_min_thickness,
                    0.05)
        check_range("analysis/obstacle_max_depth", self.obstacle_max_depth, 0.0, 0.5)
        check_range("analysis/obstacle_min_width", self.obstacle_min_width, 0.0, 0.01)
        check_range("analysis/inclusion_contrast", self.inclusion_contrast, 1.0, 20.0)
        check_range("analysis/inclusion_window", self.inclusion_window, 1e-5, 0.01)
        check_range("analysis/inclusion_mean_contrast", self.inclusion_mean_contrast, 0.0, 20.0)
        check_range("analysis/inclusion_mean_window", self.inclusion_mean_window, 1e-5, 0.02)
        check_range("analysis/inclusion_min_thickness", self.inclusion_min_thickness, 0.0, 0.02)
        check_range("analysis/grazing_angle", self.grazing_angle, 0.0, np.pi / 2)
        check_range("analysis/near_field", self.near_field, 0.0, 0.05)
        check_range("analysis/contact_min_mean", self.contact_min_mean, 0.0, 255.0)


@dataclass
class FrameLabels:
    """Voxel state per pixel (UNKNOWN where the pixel is no evidence) and the unreliable masks."""

    states: np.ndarray   # (rows, columns) uint8
    blurred: np.ndarray  # (rows, columns) bool, grazing inclusion boundary
    shadow: np.ndarray   # (rows, columns) bool, below an obstacle or the beam's last echo
    weak: np.ndarray     # (rows, columns) bool, known but under the signal level


@dataclass(frozen=True)
class FrameLevels:
    """A frame's own grey-level statistics on the local mean inside its region."""

    floor: float    # 1st percentile: the noise floor
    bright: float   # 99th percentile: the brightest echoes
    tissue: float   # median of the pixels with signal (all, when p1 is over half the median)

    def of_tissue(self, level: float) -> float:
        return self.floor + level * (self.tissue - self.floor)

    def of_bright(self, level: float) -> float:
        return self.floor + level * (self.bright - self.floor)


def _odd(pixels: float) -> int:
    return max(1, int(round(pixels)) | 1)


class ImageAnalyzer:
    def __init__(self, geometry: ImageGeometry, config: AnalysisConfig = AnalysisConfig(),
                 region: np.ndarray | None = None):
        config.validate()
        self.geometry = geometry
        self.config = config
        valid = geometry.fan_mask()
        if region is not None:
            region = np.asarray(region, dtype=bool)
            if region.shape != valid.shape:
                raise ValueError(f"region shape {region.shape} differs from the image's {valid.shape}")
            valid &= region
        self._valid_full = valid
        # Integer block averaging: factor along rows and columns, analysed size.
        self._fv = max(1, int(round(config.analysis_spacing / geometry.spacing_v)))
        self._fu = max(1, int(round(config.analysis_spacing / geometry.spacing_u)))
        self._rows, self._columns = geometry.rows // self._fv, geometry.columns // self._fu
        if self._rows < 8 or self._columns < 8:
            raise ValueError(f"image {geometry.rows}×{geometry.columns} is too small to analyse at "
                             f"analysis_spacing {config.analysis_spacing} m")
        self._valid = self._shrink(valid.astype(np.uint8) * 255) == 255
        su, sv = geometry.spacing_u * self._fu, geometry.spacing_v * self._fv
        self._su, self._sv = su, sv
        self._signal_window = (_odd(config.signal_window / su), _odd(config.signal_window / sv))
        self._inclusion_window = np.ones((_odd(config.inclusion_window / sv), _odd(config.inclusion_window / su)),
                                         np.uint8)
        self._mean_window = (_odd(config.inclusion_mean_window / su), _odd(config.inclusion_mean_window / sv))
        self._obstacle_halo = np.ones((self._mean_window[1], self._mean_window[0]), np.uint8)
        self._thickness = np.ones((max(1, int(round(config.inclusion_min_thickness / sv))), 1), np.uint8)
        self._ridge_width = np.ones((1, max(1, int(round(config.obstacle_min_width / su)))), np.uint8)
        self._crest_window = (3, _odd(4.5e-4 / sv))   # 3 beams × 0.45 mm: a crest, not a grain
        self._run = max(1, int(round(config.shadow_length / sv)))
        self._first = max(1, int(np.ceil(config.obstacle_min_thickness / sv - 1e-9)))
        self._last = max(self._first, int(config.obstacle_max_thickness / sv))
        self._max_crest = int(config.obstacle_max_depth / sv)
        top = np.where(self._valid.any(axis=0), np.argmax(self._valid, axis=0), self._rows)
        bottom = np.where(self._valid.any(axis=0), self._rows - 1 - np.argmax(self._valid[::-1], axis=0), -1)
        self._top, self._bottom = top.astype(np.int64), bottom.astype(np.int64)
        self._row_index = np.arange(self._rows)[:, None]
        below_skin = (self._row_index - self._top[None, :]) * sv
        self._near_field = self._valid & (below_skin >= config.signal_window) & (below_skin <= config.near_field)
        # Beam direction per analysed pixel (u, v): straight down for a linear probe, radial from
        # the virtual apex for a curvilinear one.
        x = (np.arange(self._columns) - (self._columns - 1) / 2.0)[None, :] * su
        depth = np.arange(self._rows)[:, None] * sv + geometry.radius
        if geometry.kind == "linear":
            x = np.zeros_like(x)
        norm = np.hypot(x / su, depth / sv) + 1e-12
        self._beam_u = np.broadcast_to(x / su / norm, (self._rows, self._columns))
        self._beam_v = np.broadcast_to(depth / sv / norm, (self._rows, self._columns))

    def _shrink(self, image: np.ndarray) -> np.ndarray:
        cropped = image[:self._rows * self._fv, :self._columns * self._fu]
        if self._fv == 1 and self._fu == 1:
            return np.ascontiguousarray(cropped)
        return cv2.resize(cropped, (self._columns, self._rows), interpolation=cv2.INTER_AREA)

    def _grow(self, mask: np.ndarray) -> np.ndarray:
        """Analysed pixels back to the frame's pixels; the few rows or columns cut off by the
        block averaging repeat their neighbour."""
        if self._fv > 1 or self._fu > 1:
            size = (mask.shape[1] * self._fu, mask.shape[0] * self._fv)
            mask = cv2.resize(mask.view(np.uint8), size, interpolation=cv2.INTER_NEAREST).view(mask.dtype)
        pad_v, pad_u = self.geometry.rows - mask.shape[0], self.geometry.columns - mask.shape[1]
        if pad_v or pad_u:
            mask = np.pad(mask, ((0, pad_v), (0, pad_u)), mode="edge")
        return mask

    def has_contact(self, image: np.ndarray) -> bool:
        if not self._valid_full.any():
            return False
        return float(image[self._valid_full].mean()) >= self.config.contact_min_mean

    def levels(self, local_mean: np.ndarray) -> FrameLevels:
        """Noise floor, bright level and tissue level of a frame's local mean (uint8), over the
        region's columns that return anything: a black column is an element without contact."""
        coupled = self._valid & (local_mean.max(axis=0) > 0)[None, :]
        histogram = np.bincount(local_mean[coupled], minlength=256).astype(np.float64)
        total = histogram.sum()
        if total == 0:
            return FrameLevels(0.0, 255.0, 255.0)
        cumulative = np.cumsum(histogram) / total
        floor = float(np.searchsorted(cumulative, 0.01))
        bright = max(float(np.searchsorted(cumulative, 0.99)), floor + 1.0)
        median = float(np.searchsorted(cumulative, 0.5))
        if floor <= 0.5 * median:
            # Shadows, padding or uncoupled (black) columns in view: the tissue level is the median
            # of the pixels above them.
            signal = int(floor + 0.03 * (bright - floor)) + 1
            tail = np.cumsum(histogram[signal:])
            tissue = float(signal + np.searchsorted(tail, 0.5 * tail[-1]))
        else:
            # One population: tissue, or a shadow's noise filling most of the frame (a probe along
            # a rib). Right under the skin no obstacle has cast a shadow yet.
            near = local_mean[self._near_field & coupled]
            tissue = max(median, float(np.median(near))) if near.size else median
        return FrameLevels(floor, bright, max(tissue, 1.0))

    def analyze(self, image: np.ndarray) -> FrameLabels:
        cfg = self.config
        small = self._shrink(image)
        local_mean = cv2.blur(small, self._signal_window)
        levels = self.levels(local_mean)
        crest = cv2.blur(small, self._crest_window)
        obstacle = np.zeros(small.shape, dtype=np.bool_)
        shadow = np.zeros(small.shape, dtype=np.bool_)
        _column_rule(crest, local_mean, self._top, self._bottom, levels.of_bright(cfg.obstacle_level),
                     levels.of_tissue(cfg.shadow_level), levels.of_tissue(cfg.shadow_rest),
                     levels.of_tissue(cfg.signal_level), cfg.shadow_echoes, self._run, self._first,
                     self._last, self._max_crest, obstacle, shadow)
        if self._ridge_width.shape[1] > 1:
            # Speckle grains are narrow; a reflector's crest extends across neighbouring beams.
            obstacle = cv2.morphologyEx(obstacle.view(np.uint8), cv2.MORPH_OPEN, self._ridge_width).view(np.bool_)
        inclusion = cv2.dilate(small, self._inclusion_window) > cfg.inclusion_contrast * levels.tissue
        if cfg.inclusion_mean_contrast > 0.0:
            # A speckle grain passes the window maximum alone; tissue that reflects throughout also
            # raises the local mean (the thesis added row and column criteria for the same reason).
            inclusion &= cv2.blur(small, self._mean_window) > cfg.inclusion_mean_contrast * levels.tissue
        # An obstacle's echo is bright too: its halo in the windows around it is not an inclusion,
        # and what is left of the echo above its crest is too thin to be one.
        inclusion &= cv2.dilate(obstacle.view(np.uint8), self._obstacle_halo) == 0
        if self._thickness.shape[0] > 1:
            inclusion = cv2.morphologyEx(inclusion.view(np.uint8), cv2.MORPH_OPEN, self._thickness).view(np.bool_)
        states = np.where(inclusion, voxel_state.INCLUSION, voxel_state.BACKGROUND).astype(np.uint8)
        states[obstacle] = voxel_state.OBSTACLE
        states[shadow | ~self._valid] = voxel_state.UNKNOWN
        known = states != voxel_state.UNKNOWN
        weak = (local_mean < levels.of_tissue(cfg.signal_level)) & ~inclusion & known
        blurred = self._grazing_boundary(inclusion) & known
        return FrameLabels(states=self._grow(states), blurred=self._grow(blurred),
                           shadow=self._grow(shadow), weak=self._grow(weak))

    def _grazing_boundary(self, inclusion: np.ndarray) -> np.ndarray:
        """Inclusion boundary pixels whose in-plane normal is more than grazing_angle off the beam.

        The normal is the gradient of the smoothed inclusion mask; it is evaluated only within
        the 3-pixel reach of the 5×5 Gaussian and 3×3 Sobel kernels from a non-inclusion pixel.
        """
        mask = inclusion.view(np.uint8)
        near = cv2.erode(mask, np.ones((7, 7), np.uint8), borderType=cv2.BORDER_REPLICATE) == 0
        v, u = np.nonzero(inclusion & near)
        result = np.zeros_like(inclusion)
        if v.size == 0:
            return result
        smooth = cv2.GaussianBlur(mask.astype(np.float32), (5, 5), 1.0)
        grad_u = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)[v, u]
        grad_v = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)[v, u]
        magnitude = np.hypot(grad_u, grad_v)
        cos_incidence = np.abs(grad_u * self._beam_u[v, u] + grad_v * self._beam_v[v, u]) / (magnitude + 1e-12)
        result[v, u] = (magnitude > 0.2) & (cos_incidence < np.cos(self.config.grazing_angle))
        return result


@numba.njit(cache=True, nogil=True)
def _column_rule(crest, local_mean, top, bottom, ridge_level, shadow_level, rest_level, signal_level, echoes,
                 run, first, last, max_crest, obstacle, shadow):
    """Fig. 4-5 per column, and the signal-lost rule; writes the obstacle and shadow masks.

    Below a row without signal from which at most a share ``echoes`` of the rows down to the
    region's bottom reach ``rest_level`` and no crest there reaches half the brightest crest above
    (nor ``signal_level``), the beam's energy is gone: reverberation ghosts, side lobes and a
    noise floor rising with depth may remain, but they are fainter than the echo that cast them
    (a cyst has tissue below it, the water of a tank its bright bottom). The column is shadow
    from there, and in any case below its last row with signal. A shadow may also start
    higher, at the first row from which the next ``run`` rows have a mean local mean below
    ``shadow_level`` and the rest is as dark.
    Where a crest of at least ``ridge_level`` lies between ``last`` and ``first`` rows above the
    shadow's start, the obstacle runs from that crest (its deepest row within 15 % of its
    maximum) down to the shadow.
    """
    rows, columns = crest.shape
    suffix = np.zeros(rows + 1)
    returns = np.zeros(rows + 1)     # rows from r down whose local mean reaches rest_level
    below = np.zeros(rows + 1)       # brightest crest from r down
    for c in range(columns):
        t, b = top[c], bottom[c]
        if b < t:
            continue
        suffix[b + 1] = returns[b + 1] = below[b + 1] = 0.0
        for r in range(b, t - 1, -1):
            suffix[r] = suffix[r + 1] + local_mean[r, c]
            returns[r] = returns[r + 1] + (local_mean[r, c] >= rest_level)
            below[r] = max(below[r + 1], crest[r, c])
        lost = b + 1                 # below the column's last row with signal nothing came back
        while lost > t and local_mean[lost - 1, c] < signal_level:
            lost -= 1
        above = 0.0                  # brightest crest above r
        for r in range(t, b - run + 2):
            if local_mean[r, c] < signal_level and returns[r] <= echoes * (b + 1 - r) \
                    and below[r] < max(0.5 * above, signal_level):
                lost = min(lost, r)
                break
            above = max(above, crest[r, c])
        found = lost
        crest_row = -1
        if b + 1 - lost >= run:      # a short dark tail at the bottom casts no obstacle
            crest_row = _crest_above(crest, c, t, lost, ridge_level, first, last, max_crest)
        for r in range(t + first, min(lost, b - run + 2)):
            if suffix[r] - suffix[r + run] < shadow_level * run and returns[r] <= echoes * (b + 1 - r) \
                    and crest[r, c] < ridge_level:
                row = _crest_above(crest, c, t, r, ridge_level, first, last, max_crest)
                if row >= 0:
                    found, crest_row = r, row
                    break
        if crest_row >= 0:
            for k in range(crest_row, found):
                obstacle[k, c] = True
        for r in range(found, b + 1):
            shadow[r, c] = True


@numba.njit(cache=True, nogil=True)
def _crest_above(crest, c, top, row, ridge_level, first, last, max_crest):
    """The crest of an obstacle whose shadow starts at ``row``: the brightest row of the echo
    between ``last`` and ``first`` rows above (the surface); of rows within 15 % of it the
    deepest, so a saturated layer above the ridge is not taken. −1 when none reaches
    ``ridge_level`` or it lies deeper than ``max_crest`` below the top."""
    if row - first < top:
        return -1
    peak = -1.0
    for k in range(max(top, row - last), row - first + 1):
        peak = max(peak, crest[k, c])
    if peak < ridge_level:
        return -1
    start = row - first
    while crest[start, c] < 0.85 * peak:
        start -= 1
    return start if start - top <= max_crest else -1
