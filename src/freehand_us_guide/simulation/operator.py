"""A simulated freehand operator: follows suggested scan paths at a human speed with hand
noise, after a reaction lag, and moves between paths in contact or lifted; a simulated
tracker reports the pose with jitter and a slow drift (the thesis saw accumulating depth and
IMU error). Deterministic under a seed."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from ..geometry import matrix_from_quaternion, quaternion_from_matrix
from ..operator_time import move_durations
from ..planner import Surface, normal_frames
from ..scan_path import ScanPath

# Time step of the noise processes; poses between steps are interpolated.
_NOISE_STEP = 0.01  # s
_CHUNK_STEPS = 4096


@dataclass(frozen=True)
class OperatorConfig:
    """How the simulated hand moves and how the simulated tracker errs (SI units)."""

    # Image quality holds below about 9 mm/s at 30 frames/s; sonographers move at a median of
    # about 16 mm/s, the pace used between paths.
    speed: float = 0.008                 # m/s along a path
    angular_speed: float = 0.35          # rad/s for fans (and rotations in transit)
    transit_speed: float = 0.016         # m/s from one path to the next
    transit_mode: str = "contact"        # contact: slide on the skin (still imaging); lifted
    lifted_height: float = 0.02          # m the probe is raised in a lifted transit
    reaction_lag: float = 0.5            # s between a new path and the first movement
    hand_noise_position: float = 5.0e-4  # m std of the hand's wander along the skin (map x, y)
    hand_noise_press: float = 2.0e-4     # m std of the pressing depth (only ever into the skin)
    hand_noise_angle: float = 0.0175     # rad std of the hand's wobble (≈ 1°)
    hand_noise_time: float = 0.5         # s correlation time of the hand's wander
    tracker_noise_position: float = 3.0e-4  # m std of the tracker's jitter
    tracker_noise_angle: float = 0.005      # rad std of the tracker's angular jitter
    tracker_drift_position: float = 2.0e-4  # m/√s random-walk drift of the reported position
    tracker_drift_angle: float = 1.0e-3     # rad/√s random-walk drift of the reported rotation
    contact_tolerance: float = 1.0e-3    # m: lifted less than this above the path, still in contact

    def validate(self) -> None:
        checks = [("speed", 1e-4 <= self.speed <= 0.2, "[1e-4, 0.2] m/s"),
                  ("angular_speed", 1e-3 <= self.angular_speed <= 10.0, "[1e-3, 10] rad/s"),
                  ("transit_speed", 1e-4 <= self.transit_speed <= 0.5, "[1e-4, 0.5] m/s"),
                  ("transit_mode", self.transit_mode in ("contact", "lifted"), "{contact, lifted}"),
                  ("lifted_height", 0.0 <= self.lifted_height <= 0.2, "[0, 0.2] m"),
                  ("reaction_lag", 0.0 <= self.reaction_lag <= 10.0, "[0, 10] s"),
                  ("hand_noise_position", 0.0 <= self.hand_noise_position <= 0.01, "[0, 0.01] m"),
                  ("hand_noise_press", 0.0 <= self.hand_noise_press <= 0.01, "[0, 0.01] m"),
                  ("hand_noise_angle", 0.0 <= self.hand_noise_angle <= 0.3, "[0, 0.3] rad"),
                  ("hand_noise_time", _NOISE_STEP <= self.hand_noise_time <= 60.0, f"[{_NOISE_STEP}, 60] s"),
                  ("tracker_noise_position", 0.0 <= self.tracker_noise_position <= 0.01, "[0, 0.01] m"),
                  ("tracker_noise_angle", 0.0 <= self.tracker_noise_angle <= 0.3, "[0, 0.3] rad"),
                  ("tracker_drift_position", 0.0 <= self.tracker_drift_position <= 0.01, "[0, 0.01] m/√s"),
                  ("tracker_drift_angle", 0.0 <= self.tracker_drift_angle <= 0.1, "[0, 0.1] rad/√s"),
                  ("contact_tolerance", 0.0 <= self.contact_tolerance <= 0.01, "[0, 0.01] m")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"operator {name}={getattr(self, name)!r} must be in {allowed}")


def rotation_from_vector(vector: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis × angle, Rodrigues)."""
    angle = float(np.linalg.norm(vector))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = np.asarray(vector) / angle
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def slerp(q0: np.ndarray, q1: np.ndarray, fraction: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions [x, y, z, w] along the short arc."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + fraction * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1.0 - fraction) * theta) * q0 + np.sin(fraction * theta) * q1) / np.sin(theta)


class _NoiseProcess:
    """A seeded random process on a fixed time grid, extended forward on demand so that its
    values depend only on the seed and the time, not on how often it is queried.

    kind ``ou``: stationary Ornstein–Uhlenbeck (std ``scale``, correlation time ``tau``);
    ``white``: independent per step (std ``scale``); ``walk``: random walk from zero
    (``scale`` per √s)."""

    def __init__(self, seed: int, stream: int, kind: str, scale: float, tau: float = 1.0, dims: int = 3):
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, stream]))
        self._kind, self._scale, self._tau, self._dims = kind, scale, tau, dims
        self._values = np.zeros((0, dims))

    def _extend(self, steps: int) -> None:
        while len(self._values) < steps:
            draws = self._rng.standard_normal((_CHUNK_STEPS, self._dims))
            last = self._values[-1] if len(self._values) else None
            if self._kind == "white":
                chunk = self._scale * draws
            elif self._kind == "walk":
                start = np.zeros(self._dims) if last is None else last
                chunk = start + np.cumsum(self._scale * np.sqrt(_NOISE_STEP) * draws, axis=0)
            else:
                keep = np.exp(-_NOISE_STEP / self._tau)
                kick = self._scale * np.sqrt(1.0 - keep ** 2)
                if last is None:  # start in the stationary distribution (none without noise)
                    draws[0] *= self._scale / kick if kick > 0.0 else 0.0
                    last = np.zeros(self._dims)
                chunk = lfilter([kick], [1.0, -keep], draws, axis=0, zi=keep * last[None, :])[0]
            self._values = np.concatenate([self._values, chunk])

    def at(self, elapsed: float) -> np.ndarray:
        position = max(elapsed, 0.0) / _NOISE_STEP
        index = int(position)
        self._extend(index + 2)
        fraction = position - index
        return (1.0 - fraction) * self._values[index] + fraction * self._values[index + 1]


class SimulatedOperator:
    """Moves a probe along scan paths like a person following the guidance display.

    Poses are probe in map (4×4). ``t`` (s) must not decrease between calls; the noise time
    axis starts at the first time the operator is asked about. Given the ``skin`` (flat or
    curved), the hand keeps the face on it whatever height the path gives (see ``true_pose``):
    nobody images hovering over the gel, and a pose the guide placed on a skin it estimated from
    drifting tracker poses can sit millimetres off the true one. Without it, the path's heights.
    """

    def __init__(self, config: OperatorConfig, seed: int, start_pose: np.ndarray, skin: Surface | None = None):
        config.validate()
        self.config = config
        self.skin = skin
        self.seed = int(seed)
        start_pose = np.asarray(start_pose, dtype=float)
        # Planned motion as key frames: time, position, quaternion, lift above the path.
        self._times = np.array([0.0])
        self._positions = start_pose[None, :3, 3].copy()
        self._quaternions = quaternion_from_matrix(start_pose[:3, :3])[None, :]
        self._lifts = np.array([0.0])
        self._t0: float | None = None
        c = config
        self._hand_position = _NoiseProcess(seed, 1, "ou", c.hand_noise_position, c.hand_noise_time)
        self._hand_press = _NoiseProcess(seed, 2, "ou", c.hand_noise_press, c.hand_noise_time, dims=1)
        self._hand_angle = _NoiseProcess(seed, 3, "ou", c.hand_noise_angle, c.hand_noise_time)
        self._tracker_position = _NoiseProcess(seed, 4, "white", c.tracker_noise_position)
        self._tracker_angle = _NoiseProcess(seed, 5, "white", c.tracker_noise_angle)
        self._drift_position = _NoiseProcess(seed, 6, "walk", c.tracker_drift_position)
        self._drift_angle = _NoiseProcess(seed, 7, "walk", c.tracker_drift_angle)

    def _elapsed(self, t: float) -> float:
        if self._t0 is None:
            self._t0 = float(t)
            self._times = self._times + self._t0
        return float(t) - self._t0

    def follow(self, path: ScanPath, t: float) -> None:
        """Start ``path`` at time ``t``: after the reaction lag, move from where the hand is meant
        to be now to the first pose, then through all poses in order."""
        if len(path.poses) == 0:
            raise ValueError(f"scan path {path.id} has no poses to follow")
        self._elapsed(t)
        c = self.config
        position, quaternion, lift = self._planned(t)
        frames = [(float(t), position, quaternion, lift)]

        def add(duration: float, position, quaternion, lift):
            frames.append((frames[-1][0] + duration, position, quaternion, lift))

        add(c.reaction_lag, position, quaternion, lift)
        first_position = path.poses[0, :3, 3]
        first_quaternion = quaternion_from_matrix(path.poses[0, :3, :3])
        move = self._duration(position, quaternion, first_position, first_quaternion, c.transit_speed)
        if c.transit_mode == "lifted":
            add(abs(c.lifted_height - lift) / c.transit_speed, position, quaternion, c.lifted_height)
            add(move, first_position, first_quaternion, c.lifted_height)
            add(c.lifted_height / c.transit_speed, first_position, first_quaternion, 0.0)
        else:
            add(max(move, lift / c.transit_speed), first_position, first_quaternion, 0.0)
        for pose in path.poses[1:]:
            target_quaternion = quaternion_from_matrix(pose[:3, :3])
            previous = frames[-1]
            add(self._duration(previous[1], previous[2], pose[:3, 3], target_quaternion, c.speed),
                pose[:3, 3].copy(), target_quaternion, 0.0)
        self._times = np.array([f[0] for f in frames])
        self._positions = np.array([f[1] for f in frames])
        self._quaternions = np.array([f[2] for f in frames])
        self._lifts = np.array([f[3] for f in frames])

    def _duration(self, p0, q0, p1, q1, speed: float) -> float:
        """The operator-time model's move (``operator_time.move_durations``), the plan's key frames."""
        ends = np.zeros((2, 4, 4))
        for end, (position, quaternion) in zip(ends, ((p0, q0), (p1, q1))):
            end[:3, :3], end[:3, 3] = matrix_from_quaternion(quaternion), position
        return float(move_durations(ends[0], ends[1], speed, self.config.angular_speed))

    def _planned(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Where the hand means to be at ``t``: position, quaternion and lift, interpolated
        linearly in position and by slerp in rotation between key frames."""
        times = self._times
        if t <= times[0] or len(times) == 1:
            return self._positions[0].copy(), self._quaternions[0].copy(), float(self._lifts[0])
        if t >= times[-1]:
            return self._positions[-1].copy(), self._quaternions[-1].copy(), float(self._lifts[-1])
        k = int(np.searchsorted(times, t, side="right")) - 1
        span = times[k + 1] - times[k]
        fraction = 0.0 if span <= 0.0 else (t - times[k]) / span
        position = (1.0 - fraction) * self._positions[k] + fraction * self._positions[k + 1]
        quaternion = slerp(self._quaternions[k], self._quaternions[k + 1], fraction)
        lift = (1.0 - fraction) * self._lifts[k] + fraction * self._lifts[k + 1]
        return position, quaternion, float(lift)

    def planned_pose(self, t: float) -> np.ndarray:
        """The pose the operator aims for at ``t`` (no hand noise)."""
        self._elapsed(t)
        position, quaternion, lift = self._planned(t)
        pose = np.eye(4)
        pose[:3, :3] = matrix_from_quaternion(quaternion)
        pose[:3, 3] = position + [0.0, 0.0, lift]
        return pose

    def true_pose(self, t: float) -> np.ndarray:
        """Where the probe really is at ``t``: the planned pose with the hand's wander along the
        skin, its pressing (only into the skin) and its wobble about the probe origin."""
        elapsed = self._elapsed(t)
        pose = self.planned_pose(t)
        wander = self._hand_position.at(elapsed)
        press = abs(self._hand_press.at(elapsed)[0])
        if self.skin is None:
            pose[:3, 3] += [wander[0], wander[1], -press]
        else:
            pose = self._on_skin(pose, wander[:2], self._planned(t)[2] - press)
        pose[:3, :3] = pose[:3, :3] @ rotation_from_vector(self._hand_angle.at(elapsed))
        return pose

    def _on_skin(self, pose: np.ndarray, wander: np.ndarray, lift: float) -> np.ndarray:
        """The planned pose put on the curved skin at its (x, y) + ``wander``, ``lift`` along the
        normal: the array (probe x) laid in the tangent plane, the tilt about it the planned beam's
        angle from the normal about that line; a path planned on this skin keeps its pose."""
        x, y = pose[0, 3] + wander[0], pose[1, 3] + wander[1]
        normal = self.skin.normal(x, y)
        frame = normal_frames(normal)
        # The planned axes in the frame of the normal: the yaw of the array, the tilt of the beam.
        local = frame.T @ pose[:3, :3]
        yaw = np.arctan2(local[1, 0], local[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        beam = local[:, 2]
        tilt = np.arctan2(-(beam[0] * -s + beam[1] * c), beam[2])
        ct, st = np.cos(tilt), np.sin(tilt)
        rotation = np.array([[c, -s * ct, s * st], [s, c * ct, -c * st], [0.0, st, ct]])  # rot_z(yaw) @ rot_x(tilt)
        result = np.eye(4)
        result[:3, :3] = frame @ rotation
        result[:3, 3] = np.array([x, y, float(self.skin.height(x, y))]) + lift * normal
        return result

    def tracked_pose(self, t: float) -> np.ndarray:
        """What the tracker reports at ``t``: the true pose with jitter and accumulated drift."""
        elapsed = self._elapsed(t)
        pose = self.true_pose(t)
        pose[:3, 3] += self._tracker_position.at(elapsed) + self._drift_position.at(elapsed)
        error = rotation_from_vector(self._tracker_angle.at(elapsed) + self._drift_angle.at(elapsed))
        pose[:3, :3] = error @ pose[:3, :3]
        return pose

    def finished(self, t: float) -> bool:
        """The operator believes the current path is done (true before any path is given)."""
        self._elapsed(t)
        return bool(t >= self._times[-1])

    def in_contact(self, t: float) -> bool:
        """The probe face touches the skin (not raised in a lifted transit)."""
        self._elapsed(t)
        return self._planned(t)[2] <= self.config.contact_tolerance
