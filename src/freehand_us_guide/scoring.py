"""The scoring rules of the next-best-view search (thesis eq. 3.1), shared by the 3D planner and
the 2D studies: what a cell is worth, and what a ray that marches through cells gains.

``cell_weights``, ``blocked_after_obstacle`` and ``ray_gain`` define the rules on arrays;
``weight_table`` and ``column_gains`` are the same rules in the form the planner's compiled
kernels use (a lookup table, and one fused pass down every vertical voxel column);
``beam_template`` and ``beam_gain`` march a tilted beam (the voxels it crosses, once each).
"""
from __future__ import annotations

import numba
import numpy as np

from . import voxel_state

_OBSTACLE = int(voxel_state.OBSTACLE)
STATE_COUNT = len(voxel_state.NAMES)


def cell_weights(state: np.ndarray, priority: np.ndarray | None, unknown_score: float,
                 priority_score: float) -> np.ndarray:
    """Eq. 3.1 per cell: unknown cells score ``unknown_score`` (``priority_score`` inside a
    priority region); known cells score 0. Obstacles are scored per ray by ``ray_gain``."""
    unknown = state == voxel_state.UNKNOWN
    weights = np.where(unknown, unknown_score, 0.0)
    if priority is not None:
        weights[unknown & priority] = priority_score
    return weights


def blocked_after_obstacle(obstacle: np.ndarray) -> np.ndarray:
    """Along the last axis (the ray, from the transducer outward): True beyond the first obstacle.

    The obstacle cell itself is seen (its surface reflects); what lies behind it is shadow.
    """
    blocked = np.zeros_like(obstacle)
    blocked[..., 1:] = np.logical_or.accumulate(obstacle, axis=-1)[..., :-1]
    return blocked


def ray_gain(weights: np.ndarray, obstacle: np.ndarray, obstacle_score: float) -> np.ndarray:
    """Eq. 3.1 summed along rays (last axis): the weights of cells before the first obstacle,
    plus ``obstacle_score`` (−100) for a ray that meets one; marching stops there."""
    stopped = np.logical_or.accumulate(obstacle, axis=-1)
    return np.where(stopped, 0.0, weights).sum(axis=-1) + obstacle_score * stopped[..., -1]


def weight_table(unknown_score: float, priority_score: float) -> np.ndarray:
    """``cell_weights`` of every (state, priority) pair, indexed ``state + STATE_COUNT * priority``."""
    states = np.tile(np.arange(STATE_COUNT, dtype=np.uint8), 2)
    priority = np.repeat([False, True], STATE_COUNT)
    return cell_weights(states, priority, unknown_score, priority_score)


@numba.njit(cache=True, nogil=True)
def column_gains(state, priority, top, bottom, table, obstacle_score):
    """``ray_gain`` of every vertical column ``state[ix, iy, :]`` marched downward from layer
    ``top[ix, iy]`` to layer ``bottom[ix, iy]`` (both included; iz = 0 is the bottom; a column
    with top < bottom is empty), with weights from ``weight_table``.

    Returns (gain, visible): gain includes ``obstacle_score`` for a column that meets an
    obstacle; visible is the weight of the cells the column sees before it (its new voxels).
    """
    nx, ny = state.shape[0], state.shape[1]
    gain = np.zeros((nx, ny))
    visible = np.zeros((nx, ny))
    for ix in range(nx):
        for iy in range(ny):
            total = 0.0
            blocked = False
            for iz in range(top[ix, iy], bottom[ix, iy] - 1, -1):
                value = state[ix, iy, iz]
                if value == _OBSTACLE:
                    blocked = True
                    break
                total += table[value + STATE_COUNT * priority[ix, iy, iz]]
            visible[ix, iy] = total
            gain[ix, iy] = total + obstacle_score if blocked else total
    return gain, visible


def beam_template(direction: np.ndarray, voxel_size: float, depth: float) -> np.ndarray:
    """(n, 3) integer voxel offsets, in beam order and each once, that a beam along ``direction``
    (unit, into the tissue) crosses from the centre of its first voxel's top face down to
    ``depth``, sampled every half voxel like the planner's march.

    The offsets are relative to that first voxel, so one template serves every start column of a
    direction (translation invariance is what makes tilted candidates affordable); straight down
    it is [0, 0, 0], [0, 0, −1], …, the layers ``column_gains`` walks for the image depth.
    """
    half = 0.5 * voxel_size
    samples = np.arange(int(np.ceil(depth / half - 1e-9)))            # sample k at k·half < depth
    points = np.array([0.5, 0.5, 1.0 - 1e-9]) + 0.5 * samples[:, None] * np.asarray(direction, dtype=float)
    cells = np.floor(points).astype(np.int64)
    new = np.ones(len(cells), dtype=bool)
    new[1:] = np.any(cells[1:] != cells[:-1], axis=1)
    return cells[new]


@numba.njit(cache=True, nogil=True, inline="always")
def beam_gain(codes, table, top, template, first, last, ix0, iy0, obstacle_score):
    """``ray_gain`` of the beam ``template[first:last]`` started in the top tissue layer of column
    (ix0, iy0): the weights it crosses before its first obstacle, plus ``obstacle_score`` there.

    A voxel weighs ``table[codes[voxel]]``; a negative entry is an obstacle. ``top`` is each
    column's top tissue layer. A column beyond the map starts at the height of the nearest map
    column, and its beam counts what it crosses once it enters the map.
    """
    nx, ny = top.shape
    iz0 = top[min(max(ix0, 0), nx - 1), min(max(iy0, 0), ny - 1)]
    total = 0.0
    for k in range(first, last):
        iz = iz0 + template[k, 2]
        if iz < 0:
            break
        ix = ix0 + template[k, 0]
        iy = iy0 + template[k, 1]
        if 0 <= ix < nx and 0 <= iy < ny:
            weight = table[codes[ix, iy, iz]]
            if weight < 0.0:
                return total + obstacle_score
            total += weight
    return total
