"""The scoring rules of the next-best-view search (thesis eq. 3.1), shared by the 3D planner and
the 2D studies: what a cell is worth, and what a ray that marches through cells gains."""
from __future__ import annotations

import numpy as np

from . import voxel_state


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
