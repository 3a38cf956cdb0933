"""Per-pixel classification of a B-mode image into voxel states (thesis §4.2, §5.1.5).

- obstacle: scanning a column from the top, a bright shallow echo (Fig. 4-5, area A) followed,
  after at most its ring-down, by a dark run (area B). Area A (the echo and its ring-down) is
  the obstacle; everything below it is its acoustic *shadow*: no evidence of anything, so it
  must not mark voxels known.
- signal lost: below a column's last pixel with signal the beam returned nothing; shadow too,
  whether an obstacle the column rule missed, attenuation or poor coupling took the energy.
- inclusion: the maximum over a 5×5 window exceeds a threshold (60 in the thesis) and the local
  mean is above a floor, which isolated bright speckle grains do not raise.
- background: everything else that carries data.
- blurred (see docs/image_analysis.md): an inclusion boundary met by the beam at grazing
  incidence; a view along the boundary's normal would resolve it (thesis §4.4).
- weak: the local signal is under a noise floor, with signal again deeper in the column (a dark
  pocket the beam crossed). Observed but unreliable like blurred; re-aiming along a normal
  cannot help it.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import voxel_state
from .geometry import ImageGeometry
from .validation import check_range


@dataclass(frozen=True)
class AnalysisConfig:
    inclusion_threshold: int = 60       # 5×5 max above this is inclusion (thesis §5.1.5)
    inclusion_window: int = 5           # pixels
    inclusion_mean: float = 45.0        # and the local mean above this (0: the thesis rule alone)
    inclusion_mean_window: int = 15     # pixels (2.25 mm), box filter for that mean
    obstacle_intensity: int = 150       # area A starts at the first pixel this bright
    obstacle_min_thickness: float = 4.0e-4  # m, thinner areas A are speckle or specular lines
    obstacle_max_thickness: float = 0.008   # m, area B must begin this close below A's start
    obstacle_max_depth: float = 0.05    # m, area A must start this shallow
    shadow_intensity: float = 12.0      # area B: mean intensity at most this
    shadow_length: float = 0.005        # m, area B: the dark run is at least this long
    weak_signal: float = 6.0            # local mean below this (outside shadows) is weak
    weak_signal_window: int = 9         # pixels, box filter for the local mean
    grazing_angle: float = 1.0472       # rad (60°): boundaries met more obliquely are blurred
    contact_min_mean: float = 1.0       # a frame darker than this has no acoustic coupling

    def validate(self) -> None:
        check_range("inclusion_threshold", self.inclusion_threshold, 1, 254)
        check_range("inclusion_window", self.inclusion_window, 1, 31)
        check_range("inclusion_mean", self.inclusion_mean, 0.0, 255.0)
        check_range("inclusion_mean_window", self.inclusion_mean_window, 1, 63)
        check_range("obstacle_intensity", self.obstacle_intensity, 1, 255)
        check_range("obstacle_min_thickness", self.obstacle_min_thickness, 0.0, 0.02)
        check_range("obstacle_max_thickness", self.obstacle_max_thickness, self.obstacle_min_thickness, 0.05)
        check_range("obstacle_max_depth", self.obstacle_max_depth, 0.0, 0.5)
        check_range("shadow_intensity", self.shadow_intensity, 0.0, 255.0)
        check_range("shadow_length", self.shadow_length, 1e-4, 0.1)
        check_range("weak_signal", self.weak_signal, 0.0, 255.0)
        check_range("weak_signal_window", self.weak_signal_window, 1, 63)
        check_range("grazing_angle", self.grazing_angle, 0.0, np.pi / 2)
        check_range("contact_min_mean", self.contact_min_mean, 0.0, 255.0)


@dataclass
class FrameLabels:
    """Voxel state per pixel (UNKNOWN where the pixel is no evidence) and the unreliable masks."""

    states: np.ndarray   # (rows, columns) uint8
    blurred: np.ndarray  # (rows, columns) bool, grazing inclusion boundary
    shadow: np.ndarray   # (rows, columns) bool, below a detected obstacle
    weak: np.ndarray     # (rows, columns) bool, known but under the noise floor


class ImageAnalyzer:
    def __init__(self, geometry: ImageGeometry, config: AnalysisConfig = AnalysisConfig()):
        config.validate()
        self.geometry = geometry
        self.config = config
        self._valid = geometry.fan_mask()
        self._rows = np.arange(geometry.rows)[:, None]
        # Beam direction per pixel in image coordinates (u, v): straight down for a linear
        # probe, radial from the virtual apex for a curvilinear one.
        x = geometry.column_offsets()[None, :] / geometry.spacing_u
        depth = (geometry.row_depths()[:, None] + geometry.radius) / geometry.spacing_v
        if geometry.kind == "linear":
            x = np.zeros_like(x)
        norm = np.hypot(x, depth) + 1e-12
        self._beam_u = np.broadcast_to(x / norm, (geometry.rows, geometry.columns))
        self._beam_v = np.broadcast_to(depth / norm, (geometry.rows, geometry.columns))

    def has_contact(self, image: np.ndarray) -> bool:
        return float(image.mean()) >= self.config.contact_min_mean

    def analyze(self, image: np.ndarray) -> FrameLabels:
        cfg = self.config
        shadow, obstacle = self._obstacles(image)
        window = np.ones((cfg.inclusion_window, cfg.inclusion_window), np.uint8)
        inclusion = cv2.dilate(image, window) > cfg.inclusion_threshold
        if cfg.inclusion_mean > 0.0:
            # A speckle grain passes the 5×5 max alone; tissue that reflects throughout also
            # raises the local mean (the thesis added row and column criteria for the same reason).
            size = (cfg.inclusion_mean_window, cfg.inclusion_mean_window)
            inclusion &= cv2.blur(image, size) > cfg.inclusion_mean
        local_mean = cv2.blur(image.astype(np.float32), (cfg.weak_signal_window, cfg.weak_signal_window))
        shadow |= self._signal_lost(local_mean) & ~obstacle
        states = np.where(inclusion, voxel_state.INCLUSION, voxel_state.BACKGROUND).astype(np.uint8)
        states[obstacle] = voxel_state.OBSTACLE
        states[shadow | ~self._valid] = voxel_state.UNKNOWN

        known = states != voxel_state.UNKNOWN
        weak = (local_mean < cfg.weak_signal) & ~inclusion & known
        blurred = self._grazing_boundary(inclusion) & known
        return FrameLabels(states=states, blurred=blurred, shadow=shadow, weak=weak)

    def _obstacles(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fig. 4-5 column rule; returns (shadow, obstacle) masks.

        Area A starts at a column's first pixel of at least ``obstacle_intensity`` (no deeper
        than ``obstacle_max_depth``); area B is the first run of ``shadow_length`` whose mean is
        at most ``shadow_intensity`` and that starts, on a pixel darker than
        ``obstacle_intensity``, between ``obstacle_min_thickness`` and ``obstacle_max_thickness``
        below A's start. A real reflector rings down over a few millimetres before its shadow,
        so B need not follow A's brightest pixels directly.
        """
        cfg, geo = self.config, self.geometry
        rows = geo.rows
        length = min(rows, max(1, int(round(cfg.shadow_length / geo.spacing_v))))
        max_start_row = min(rows - 1, int(cfg.obstacle_max_depth / geo.spacing_v))
        bright = image[:max_start_row + 1] >= cfg.obstacle_intensity
        shadow = np.zeros(image.shape, dtype=bool)
        obstacle = np.zeros(image.shape, dtype=bool)
        columns = np.flatnonzero(bright.any(axis=0))
        if columns.size == 0:
            return shadow, obstacle
        column_image = image[:, columns]
        start = np.argmax(bright[:, columns], axis=0)
        cumulative = np.zeros((rows + 1, columns.size), dtype=np.int32)
        np.cumsum(column_image, axis=0, dtype=np.int32, out=cumulative[1:])
        # dark[r]: the run of `length` rows from r has a mean of at most shadow_intensity.
        dark = cumulative[length:] - cumulative[:-length] <= cfg.shadow_intensity * length
        dark &= column_image[:dark.shape[0]] < cfg.obstacle_intensity   # B starts below A's bright pixels
        first = max(1, int(np.ceil(cfg.obstacle_min_thickness / geo.spacing_v - 1e-9)))
        last = int(cfg.obstacle_max_thickness / geo.spacing_v)
        offset = self._rows[:dark.shape[0]] - start[None, :]
        dark &= (offset >= first) & (offset <= last)
        found = dark.any(axis=0)
        top = np.where(found, start, rows)
        bottom = np.where(found, np.argmax(dark, axis=0), rows)
        obstacle[:, columns] = (self._rows >= top) & (self._rows < bottom)
        shadow[:, columns] = self._rows >= bottom
        return shadow, obstacle

    def _signal_lost(self, local_mean: np.ndarray) -> np.ndarray:
        """Pixels below their column's last pixel with signal (local mean ≥ ``weak_signal``).

        A beam that never returns an echo again has lost its energy, to an obstacle whose echo
        the column rule missed (met obliquely, its specular echo goes elsewhere), to attenuation
        or to poor coupling; what lies below its last echo was not seen.
        """
        signal = (local_mean >= self.config.weak_signal) & self._valid
        last = np.where(signal.any(axis=0), self.geometry.rows - 1 - np.argmax(signal[::-1], axis=0), -1)
        return self._rows > last[None, :]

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
