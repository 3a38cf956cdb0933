"""How long a scan path takes the operator: what a session costs (issue 18).

A path takes a reaction time, a move from where the probe is to its first pose, then the moves
from pose to pose. Each move lasts as long as its slower part: the distance at the operator's
speed (along a path) or transit speed (to its start), or the rotation at the angular speed. The
simulated operator (``simulation.operator``) moves by the same rule, so with its settings the
estimate is its time up to the hand's noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scan_path import rotation_angle
from .validation import check_range


@dataclass(frozen=True)
class OperatorTimeConfig:
    """The operator the guidance plans for (SI units); defaults: the product's simulated operator."""

    speed: float = 0.008             # m/s along a path: image quality holds below ≈ 9 mm/s
    angular_speed: float = 0.35      # rad/s, fans and rotations
    transit_speed: float = 0.016     # m/s from one path to the next (sonographers' median pace)
    reaction_time: float = 0.5       # s from a new suggestion to the first movement

    def validate(self) -> None:
        check_range("operator_time/speed", self.speed, 1e-4, 0.2)
        check_range("operator_time/angular_speed", self.angular_speed, 1e-3, 10.0)
        check_range("operator_time/transit_speed", self.transit_speed, 1e-4, 0.5)
        check_range("operator_time/reaction_time", self.reaction_time, 0.0, 60.0)


def move_durations(start: np.ndarray, end: np.ndarray, speed: float, angular_speed: float) -> np.ndarray:
    """Seconds for each move from pose ``start[k]`` to ``end[k]`` (each (..., 4, 4)): the longer of
    the translation at ``speed`` and the rotation at ``angular_speed``."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    distance = np.linalg.norm(end[..., :3, 3] - start[..., :3, 3], axis=-1)
    angle = rotation_angle(start[..., :3, :3], end[..., :3, :3])
    return np.maximum(distance / speed, angle / angular_speed)


def path_duration(poses: np.ndarray, start_pose: np.ndarray | None, config: OperatorTimeConfig) -> float:
    """Expected seconds to perform ``poses`` ((n, 4, 4), in order) from ``start_pose`` (None: the
    probe is already at the first pose)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    if len(poses) == 0:
        return 0.0
    total = config.reaction_time
    if start_pose is not None:
        total += float(move_durations(start_pose, poses[0], config.transit_speed, config.angular_speed))
    if len(poses) > 1:
        total += float(move_durations(poses[:-1], poses[1:], config.speed, config.angular_speed).sum())
    return total
