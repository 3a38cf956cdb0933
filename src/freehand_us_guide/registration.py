"""Pixel-based registration of classified B-mode frames into the voxel map (thesis §4.1.2).

Latest value wins across frames; within one frame the higher state wins where several samples
land in one voxel (voxel_state order: a thin obstacle or inclusion is not erased by the
background around it). The image is sampled in blocks of about half a voxel, so that the voxels
the plane crosses are hit while the work per frame stays small; a block takes the state of its
centre pixel, or obstacle when any of its pixels is one (obstacles are thin and must not slip
between samples). Pixel positions are built from the top-centre origin and per-column and
per-row steps in the world (eq. 4.4), not by a matrix product per pixel.

Unreliable samples (blurred or weak, docs/image_analysis.md) fill only voxels that have no
reliable view yet, and flag them with their reason; a reliable sample overwrites the state and
clears both flags.
"""
from __future__ import annotations

import numba
import numpy as np

from . import voxel_state
from .geometry import ImageGeometry
from .image_analysis import FrameLabels
from .voxel_map import VoxelMap

_UNKNOWN = int(voxel_state.UNKNOWN)
_OBSTACLE = int(voxel_state.OBSTACLE)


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
        self._ends_u = np.minimum(self._starts_u + block_u, geometry.columns)
        self._ends_v = np.minimum(self._starts_v + block_v, geometry.rows)
        self._u = (self._starts_u + self._ends_u - 1) // 2
        self._v = (self._starts_v + self._ends_v - 1) // 2
        # Which frame wrote each voxel last, and whether reliably (see _register_blocks).
        self._stamp = np.zeros(voxel_map.size, dtype=np.int64)
        self._frames = 0

    def block_positions(self, probe_pose: np.ndarray) -> np.ndarray:
        """World positions (blocks along v, blocks along u, 3) of the block centres (eq. 4.3–4.4)."""
        first_column, step_u, step_v = self.geometry.pixel_steps_in_world(probe_pose)
        return (first_column + self._v[:, None, None] * step_v) + self._u[None, :, None] * step_u

    def register(self, labels: FrameLabels, probe_pose: np.ndarray) -> int:
        """Write one frame into the map; returns the number of voxel writes."""
        first_column, step_u, step_v = self.geometry.pixel_steps_in_world(probe_pose)
        self._frames += 1
        voxel_map = self.map
        return _register_blocks(
            np.ascontiguousarray(labels.states), np.ascontiguousarray(labels.blurred),
            np.ascontiguousarray(labels.weak),
            self._starts_u, self._ends_u, self._u, self._starts_v, self._ends_v, self._v,
            first_column, step_u, step_v, voxel_map.origin, 1.0 / voxel_map.voxel_size,
            np.asarray(voxel_map.shape, dtype=np.int64), voxel_map.state.reshape(-1),
            voxel_map.blurred.reshape(-1), voxel_map.weak.reshape(-1), self._stamp, 2 * self._frames)


@numba.njit(cache=True, nogil=True)
def _register_blocks(states, blurred, weak, starts_u, ends_u, centre_u, starts_v, ends_v, centre_v,
                     first_column, step_u, step_v, origin, inv_voxel, shape, state_grid, blurred_grid,
                     weak_grid, stamp, reliable_tag):
    """One pass over the blocks of a frame. ``stamp`` holds, per voxel, ``reliable_tag`` (this
    frame wrote it reliably), ``reliable_tag − 1`` (this frame wrote it unreliably) or an older
    tag. Within a frame, blurred beats weak: it is the reason a REFINE view can remove.
    """
    unreliable_tag = reliable_tag - 1
    nx, ny, nz = shape[0], shape[1], shape[2]
    writes = 0
    for bv in range(centre_v.size):
        v = centre_v[bv]
        # eq. 4.4: the row's first pixel from the top-centre origin, then a step per column.
        row_x = first_column[0] + v * step_v[0] - origin[0]
        row_y = first_column[1] + v * step_v[1] - origin[1]
        row_z = first_column[2] + v * step_v[2] - origin[2]
        for bu in range(centre_u.size):
            u = centre_u[bu]
            value = states[v, u]
            grazing = blurred[v, u]
            faint = weak[v, u]
            if value != _OBSTACLE:
                for pv in range(starts_v[bv], ends_v[bv]):
                    for pu in range(starts_u[bu], ends_u[bu]):
                        if states[pv, pu] == _OBSTACLE:
                            value = _OBSTACLE
                            grazing = blurred[pv, pu]
                            faint = weak[pv, pu]
            if value == _UNKNOWN:
                continue
            ix = int(np.floor((row_x + u * step_u[0]) * inv_voxel))
            iy = int(np.floor((row_y + u * step_u[1]) * inv_voxel))
            iz = int(np.floor((row_z + u * step_u[2]) * inv_voxel))
            if ix < 0 or ix >= nx or iy < 0 or iy >= ny or iz < 0 or iz >= nz:
                continue
            flat = (ix * ny + iy) * nz + iz
            seen = stamp[flat]
            if not (grazing or faint):
                if seen == reliable_tag:
                    state_grid[flat] = max(state_grid[flat], value)
                else:
                    state_grid[flat] = value
                    blurred_grid[flat] = False
                    weak_grid[flat] = False
                    stamp[flat] = reliable_tag
                writes += 1
            elif seen == unreliable_tag:
                state_grid[flat] = max(state_grid[flat], value)
                if grazing:
                    blurred_grid[flat] = True
                    weak_grid[flat] = False
                writes += 1
            elif seen != reliable_tag and (state_grid[flat] == _UNKNOWN or blurred_grid[flat] or weak_grid[flat]):
                state_grid[flat] = value
                blurred_grid[flat] = grazing
                weak_grid[flat] = not grazing
                stamp[flat] = unreliable_tag
                writes += 1
    return writes
