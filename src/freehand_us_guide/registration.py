"""Pixel-based registration of classified B-mode frames into the voxel map (thesis §4.1.2).

Latest value wins across frames. Within one frame the image is sampled in blocks of about half a
voxel, so that the voxels the plane crosses are hit while the work per frame stays small; a block
takes the state of its centre pixel, or obstacle when any of its pixels is one (obstacles are
thin and must not slip between samples). Pixel positions are built from the top-centre origin and per-column and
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
        block_u = max(1, int(half_voxel // geometry.spacing_u))
        block_v = max(1, int(half_voxel // geometry.spacing_v))
        # Blocks start every block_u / block_v pixels; the last one may be narrower. Each block is
        # represented by its centre pixel, at that pixel's exact position.
        self._starts_u = np.arange(0, geometry.columns, block_u)
        self._starts_v = np.arange(0, geometry.rows, block_v)
        ends_u = np.minimum(self._starts_u + block_u, geometry.columns)
        ends_v = np.minimum(self._starts_v + block_v, geometry.rows)
        self._u = (self._starts_u + ends_u - 1) // 2
        self._v = (self._starts_v + ends_v - 1) // 2

    def _pool(self, labels: FrameLabels) -> tuple[np.ndarray, np.ndarray]:
        """State and blurred flag of each block's centre pixel; any obstacle pixel makes it obstacle."""
        states = labels.states[np.ix_(self._v, self._u)].copy()
        obstacle = (labels.states == voxel_state.OBSTACLE).view(np.uint8)
        obstacle = np.maximum.reduceat(np.maximum.reduceat(obstacle, self._starts_v, axis=0), self._starts_u, axis=1)
        states[obstacle.astype(bool)] = voxel_state.OBSTACLE
        return states, labels.blurred[np.ix_(self._v, self._u)]

    def block_positions(self, probe_pose: np.ndarray) -> np.ndarray:
        """World positions (blocks along v, blocks along u, 3) of the block centres (eq. 4.3–4.4)."""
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
