"""Scan paths suggested to the operator, and detection of their completion from the tracked pose."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class PathKind(IntEnum):
    """Same values as the constants of freehand_us_guide/ScanPath."""

    INITIAL = 0
    LINEAR = 1
    FAN = 2
    REFINE = 3


@dataclass
class ScanPath:
    """A sequence of probe poses (4×4, probe in map) to be followed in order."""

    id: int
    kind: PathKind
    poses: np.ndarray                  # (n, 4, 4)
    anchor: np.ndarray                 # (4, 4)
    expected_gain: float = 0.0
    description: str = ""
    expected_duration: float = 0.0     # s the operator needs for it from where the probe was (operator_time)

    def __post_init__(self):
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 4, 4)
        self.anchor = np.asarray(self.anchor, dtype=float)

    def state(self) -> dict:
        """Everything that makes this path, as copies (a saved session must not see later edits)."""
        return {"id": int(self.id), "kind": self.kind.name, "poses": self.poses.copy(), "anchor": self.anchor.copy(),
                "expected_gain": float(self.expected_gain), "description": self.description,
                "expected_duration": float(self.expected_duration)}

    @classmethod
    def from_state(cls, state: dict) -> "ScanPath":
        return cls(id=int(state["id"]), kind=PathKind[state["kind"]], poses=state["poses"], anchor=state["anchor"],
                   expected_gain=float(state["expected_gain"]), description=state["description"],
                   expected_duration=float(state.get("expected_duration", 0.0)))


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians between rotations a and b (each (..., 3, 3))."""
    relative = np.einsum("...ji,...jk->...ik", a, b)
    cos = (np.trace(relative, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


@dataclass
class CompletionConfig:
    """Tolerances for deciding that the operator has performed a path.

    They must exceed the operator's pose noise plus tracker drift (the thesis disabled its
    Euclidean check because tracking errors tripped it). A waypoint counts as reached when it is
    the waypoint nearest to the tracked probe and within ``position_tolerance`` and
    ``angle_tolerance`` of it; "nearest" keeps a probe that rests at one end of a short sweep
    from ticking off the whole sweep at once. The first waypoint also counts when the probe is
    within tolerance of it and nearer to it, in waypoints, than to the other end, and the last
    one when the nearest waypoint is within ``PathProgress.bridge`` of it: drift along the path
    may keep an end from ever being the nearest waypoint. The last one is held closer because
    the next path is planned as soon as it counts: counted from 8 mm away, sweeps ended a median
    0.93 s (about 7 mm) before the simulated hand reached their end (docs/evaluation.md).
    """

    position_tolerance: float = 0.008   # m
    angle_tolerance: float = 0.14       # rad (≈ 8°)
    required_fraction: float = 0.8      # of waypoints reached, the first and the last included


@dataclass
class PathProgress:
    """Which waypoints of a path the tracked probe has reached so far."""

    path: ScanPath
    config: CompletionConfig = field(default_factory=CompletionConfig)

    # Moving from one reached waypoint to another this close (in waypoints) reaches those between:
    # noise may make a neighbour the nearest one while the probe passes a waypoint.
    bridge: int = 3

    def __post_init__(self):
        self.reached = np.zeros(len(self.path.poses), dtype=bool)
        self._last: int | None = None

    def update(self, probe_pose: np.ndarray) -> None:
        cfg = self.config
        distance = np.linalg.norm(self.path.poses[:, :3, 3] - probe_pose[:3, 3], axis=1)
        angle = rotation_angle(self.path.poses[:, :3, :3], probe_pose[:3, :3])
        nearest = int(np.argmin(distance / cfg.position_tolerance + angle / cfg.angle_tolerance))
        within = (distance <= cfg.position_tolerance) & (angle <= cfg.angle_tolerance)
        last = len(within) - 1
        if within[0] and nearest <= last - nearest:
            self.reached[0] = True
        if within[last] and last - nearest <= min(nearest, self.bridge):
            self.reached[last] = True
        if not within[nearest]:
            return
        self.reached[nearest] = True
        if self._last is not None and abs(nearest - self._last) <= self.bridge:
            self.reached[min(nearest, self._last):max(nearest, self._last) + 1] = True
        self._last = nearest

    def state(self) -> dict:
        """The waypoints reached and the last one: a resumed path keeps the operator's progress."""
        return {"reached": self.reached.copy(), "last": self._last}

    def restore(self, state: dict) -> None:
        reached = np.asarray(state["reached"], dtype=bool)
        if reached.shape != self.reached.shape:
            raise ValueError(f"saved progress has {reached.size} waypoints, the path {self.reached.size}")
        self.reached = reached.copy()
        self._last = None if state["last"] is None else int(state["last"])

    @property
    def fraction(self) -> float:
        return float(self.reached.mean()) if len(self.reached) else 1.0

    @property
    def complete(self) -> bool:
        return bool(self.reached[0] and self.reached[-1]) and self.fraction >= self.config.required_fraction
