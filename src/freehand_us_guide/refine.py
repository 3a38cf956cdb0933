"""Turning per-voxel re-aiming poses from the scan-plane estimator into a few REFINE paths."""
from __future__ import annotations

import numpy as np

from .scan_path import rotation_angle
from .voxel_map import VoxelMap


def sample_targets(voxel_map: VoxelMap, targets: np.ndarray, max_queries: int) -> np.ndarray:
    """Centres of at most ``max_queries`` target voxels, evenly spread over them (the estimator's
    service answers one query at a time; thousands suffice to find the few REFINE poses)."""
    centres = voxel_map.centers_of(np.flatnonzero(targets))
    if len(centres) <= max_queries:
        return centres
    return centres[np.linspace(0, len(centres) - 1, max_queries).astype(int)]


def views_along_normal(voxels: np.ndarray, inner_normals: np.ndarray, skin_points: np.ndarray,
                       max_angle: float) -> np.ndarray:
    """Which answers look at the voxel within ``max_angle`` of its surface normal.

    The estimator's eq. 4.9 fallback returns the best skin point even when the normal points away
    from the skin; such a view is as oblique as the one that left the voxel blurred.
    """
    beam = np.asarray(skin_points, dtype=float) - np.asarray(voxels, dtype=float)
    cos = np.einsum("ij,ij->i", beam, inner_normals) / (np.linalg.norm(beam, axis=1) + 1e-12)
    return cos >= np.cos(max_angle)


def group_poses(poses: np.ndarray, max_groups: int, position_tolerance: float = 0.01,
                angle_tolerance: float = np.radians(15.0)) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Greedy grouping: repeatedly take the pose that is close to the most others.

    Returns representative poses and the indices of the poses (blurred voxels) each one serves,
    largest group first.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    if len(poses) == 0:
        return [], []
    distance = np.linalg.norm(poses[:, None, :3, 3] - poses[None, :, :3, 3], axis=-1)
    angle = rotation_angle(poses[:, None, :3, :3], poses[None, :, :3, :3])
    close = (distance <= position_tolerance) & (angle <= angle_tolerance)
    remaining = np.ones(len(poses), dtype=bool)
    chosen, members = [], []
    while remaining.any() and len(chosen) < max_groups:
        support = (close & remaining[None, :]).sum(axis=1) * remaining
        best = int(np.argmax(support))
        chosen.append(poses[best])
        members.append(np.flatnonzero(close[best] & remaining))
        remaining &= ~close[best]
    return chosen, members
