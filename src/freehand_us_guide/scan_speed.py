"""Scanning-speed feedback: consecutive image planes farther apart than a voxel leave voxels no
image crossed (holes), whether the probe slides too fast or tilts faster than the frame rate
allows (the deep end of the image moves most). Said while it happens, so the operator slows down."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import ImageGeometry
from .validation import check_range


@dataclass(frozen=True)
class SpeedConfig:
    hold: float = 1.0             # s a warning stays after the last pair of frames too far apart
    max_interval: float = 0.5     # s; frames further apart in time are a pause, not a fast sweep

    def validate(self) -> None:
        check_range("speed/hold", self.hold, 0.0, 60.0)
        check_range("speed/max_interval", self.max_interval, 0.01, 10.0)


class ScanSpeedMonitor:
    """Compares each registered image's plane with the previous one."""

    def __init__(self, geometry: ImageGeometry, voxel_size: float, config: SpeedConfig = SpeedConfig()):
        config.validate()
        self.config, self.voxel_size = config, voxel_size
        u, v = [0, geometry.columns - 1], [0, geometry.rows - 1]
        corners = geometry.pixel_to_probe(np.array([u[0], u[1], u[0], u[1]]), np.array([v[0], v[0], v[1], v[1]]))
        self._corners = np.c_[corners, np.ones(4)].T           # face (0, 1) and deep (2, 3) corners
        self._last: tuple[np.ndarray, float] | None = None
        self._warning, self._until = "", -np.inf

    def update(self, probe_pose: np.ndarray, t: float) -> None:
        corners = (probe_pose @ self._corners)[:3].T
        if self._last is not None and 0.0 < t - self._last[1] <= self.config.max_interval:
            dt = t - self._last[1]
            moved = np.linalg.norm(corners - self._last[0], axis=1)
            spacing, face = float(moved.max()), float(moved[:2].max())
            if spacing > self.voxel_size:
                mm, limit = 1e3 * spacing, 1e3 * self.voxel_size
                if face > self.voxel_size:
                    self._warning = (f"moving too fast: image planes {mm:.1f} mm apart, at most {limit:.1f} mm "
                                     f"(one voxel); slide at most {limit / dt:.0f} mm/s")
                else:
                    self._warning = (f"tilting too fast: the deep end of the image moves {mm:.1f} mm between "
                                     f"frames, at most {limit:.1f} mm; tilt slower")
                self._until = t + self.config.hold
        self._last = (corners, t)

    def warning(self, t: float) -> str:
        """The latest warning while it holds; "" when the scan is slow enough."""
        return self._warning if t <= self._until else ""
