"""Pixel-based registration of classified B-mode frames into the voxel map (thesis §4.1.2).

Latest value wins across frames. Within one frame the image is pooled into blocks of about half
a voxel, so that every voxel the plane crosses is hit while the work per frame stays small; a
block takes its highest-priority state (obstacle > inclusion > background) and is blurred only
when all its pixels are. Pixel positions are built from the top-centre origin and per-column and
per-row steps in the world (eq. 4.4), not by a matrix product per pixel.
"""
from __future__ import annotations

import numpy as np

from . import voxel_state
from .geometry import ImageGeometry
from .image_analysis import FrameLabels
from .voxel_map import VoxelMap


class Registrar:
    def __init__(self, geometry: ImageGeometry, voxel_map: VoxelMap):
        self.geometry = geometry
        self.map = voxel_map
        half_voxel = 0.5 * voxel_map.voxel_size
        self.block_u = max(1, int(half_voxel // geometry.spacing_u))
        self.block_v = max(1, int(half_voxel // geometry.spacing_v))
        self.block_rows = geometry.rows // self.block_v
        self.block_columns = geometry.columns // self.block_u
        # Block centres in pixel units, relative to the first column / first row.
        self._u = (np.arange(self.block_columns) + 0.5) * self.block_u - 0.5
        self._v = (np.arange(self.block_rows) + 0.5) * self.block_v - 0.5

    def _pool(self, labels: FrameLabels) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = self.block_rows * self.block_v, self.block_columns * self.block_u
        shape = (self.block_rows, self.block_v, self.block_columns, self.block_u)
        states = labels.states[:rows, :cols].reshape(shape).max(axis=(1, 3))
        blurred = labels.blurred[:rows, :cols].reshape(shape).all(axis=(1, 3))
        return states, blurred

    def block_positions(self, probe_pose: np.ndarray) -> np.ndarray:
        """World positions (block_rows, block_columns, 3) of the block centres (eq. 4.3–4.4)."""
        first_column, step_u, step_v = self.geometry.pixel_steps_in_world(probe_pose)
        return (first_column + self._v[:, None, None] * step_v) + self._u[None, :, None] * step_u

    def register(self, labels: FrameLabels, probe_pose: np.ndarray) -> int:
        """Write one frame into the map; returns the number of voxel writes."""
        states, blurred = self._pool(labels)
        flat, inside = self.map.index_of(self.block_positions(probe_pose))
        known = inside & (states != voxel_state.UNKNOWN)
        state_grid = self.map.state.reshape(-1)
        blurred_grid = self.map.blurred.reshape(-1)
        # Unreliable evidence fills voxels that have no reliable observation yet.
        weak = known & blurred
        weak_flat = flat[weak]
        open_to_weak = (state_grid[weak_flat] == voxel_state.UNKNOWN) | blurred_grid[weak_flat]
        weak_flat, weak_states = weak_flat[open_to_weak], states[weak][open_to_weak]
        strong = known & ~blurred
        strong_flat, strong_states = flat[strong], states[strong]
        for value in (voxel_state.BACKGROUND, voxel_state.INCLUSION, voxel_state.OBSTACLE):
            target = weak_flat[weak_states == value]
            state_grid[target] = value
            blurred_grid[target] = True
        for value in (voxel_state.BACKGROUND, voxel_state.INCLUSION, voxel_state.OBSTACLE):
            target = strong_flat[strong_states == value]
            state_grid[target] = value
            blurred_grid[target] = False
        return int(weak_flat.size + strong_flat.size)
