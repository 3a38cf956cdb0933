"""Rigid transforms and the B-mode image geometry shared by every part of the package.

Frames (REP-103): ``map`` z up; ``probe`` x along the element array (image u), y along the
elevation (out of the image plane), z up the probe handle, origin at the centre of the
transducer face; ``us_image`` origin at the top centre of the image, x along u (columns),
y along v (rows, into the tissue), z = x × y (= probe y). The image plane is probe y = 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validation import check_range

# Fixed rotation probe → us_image: image x = probe x, image y = −probe z, image z = probe y.
PROBE_TO_IMAGE_ROTATION = np.array([[1.0, 0.0, 0.0],
                                    [0.0, 0.0, 1.0],
                                    [0.0, -1.0, 0.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_pose(rotation: np.ndarray, translation) -> np.ndarray:
    """4×4 homogeneous transform from a 3×3 rotation and a translation."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def invert_pose(pose: np.ndarray) -> np.ndarray:
    rotation = pose[:3, :3]
    return make_pose(rotation.T, -rotation.T @ pose[:3, 3])


def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion [x, y, z, w] of a rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def matrix_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a quaternion [x, y, z, w]; the quaternion is normalised first."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def upright_probe_pose(x: float, y: float, z: float, yaw: float, tilt: float = 0.0) -> np.ndarray:
    """Probe pose touching the surface at (x, y, z), pointing down, array rotated by yaw about z
    and tilted by ``tilt`` about the contact line (the probe x axis): a fan sweep's parameter."""
    return make_pose(rot_z(yaw) @ rot_x(tilt), [x, y, z])


@dataclass(frozen=True)
class ImageGeometry:
    """Size and pixel spacing of the B-mode image and the transducer shape.

    ``kind`` linear: every column is a beam straight down the probe. ``kind`` curvilinear:
    beams fan out from a virtual apex ``radius`` above the face; pixels outside the fan carry
    no data (``fan_mask``). The pixel → probe mapping is the same for both (thesis eq. 4.3).
    """

    rows: int = 459
    columns: int = 394
    spacing_u: float = 1.5e-4  # m per column
    spacing_v: float = 1.5e-4  # m per row
    kind: str = "linear"
    radius: float = 0.0        # m, curvilinear only
    fan_angle: float = 0.0     # rad, full opening angle, curvilinear only
    data_region: tuple[int, ...] = ()    # (x, y, width, height) pixels that carry image data; (): all

    @property
    def width(self) -> float:
        return (self.columns - 1) * self.spacing_u

    @property
    def depth(self) -> float:
        return (self.rows - 1) * self.spacing_v

    def column_offsets(self) -> np.ndarray:
        """Lateral position of each column centre along probe x, metres (eq. 4.3, u_n · s_u)."""
        return (np.arange(self.columns) - (self.columns - 1) / 2.0) * self.spacing_u

    def row_depths(self) -> np.ndarray:
        """Depth of each row below the transducer face, metres (eq. 4.3, v_n · s_v)."""
        return np.arange(self.rows) * self.spacing_v

    def pixel_to_probe(self, u, v) -> np.ndarray:
        """Probe-frame points [x, 0, −depth] of pixel coordinates (thesis eq. 4.3)."""
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        x = (u - (self.columns - 1) / 2.0) * self.spacing_u
        return np.stack([x, np.zeros_like(x), -v * self.spacing_v], axis=-1)

    def probe_to_pixel(self, points: np.ndarray) -> np.ndarray:
        """Inverse of pixel_to_probe for points in the image plane: (..., 2) array of (u, v)."""
        points = np.asarray(points, dtype=float)
        u = points[..., 0] / self.spacing_u + (self.columns - 1) / 2.0
        v = -points[..., 2] / self.spacing_v
        return np.stack([u, v], axis=-1)

    def fan_mask(self) -> np.ndarray:
        """Pixels that carry data: all of them for a linear probe, the fan for a curvilinear one,
        within ``data_region`` (a PLUS clip rectangle, a frame grabber's image area) when given."""
        mask = np.ones((self.rows, self.columns), dtype=bool)
        if self.kind != "linear":
            x = self.column_offsets()[None, :]
            depth = self.row_depths()[:, None] + self.radius
            mask = (np.abs(np.arctan2(x, depth)) <= self.fan_angle / 2.0) & (np.hypot(x, depth) >= self.radius)
        if self.data_region:
            x, y, width, height = (int(v) for v in self.data_region)
            inside = np.zeros_like(mask)
            inside[max(y, 0):y + height, max(x, 0):x + width] = True
            mask &= inside
        return mask

    def pixel_steps_in_world(self, image_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World position of the top-centre pixel origin and the per-column and per-row steps.

        Registration builds every pixel position from these three vectors instead of a matrix
        product per pixel (thesis eq. 4.4). ``image_pose`` is the probe pose in the map.
        """
        rotation = image_pose[:3, :3]
        step_u = self.spacing_u * rotation[:, 0]
        step_v = -self.spacing_v * rotation[:, 2]
        first_column = image_pose[:3, 3] - (self.columns - 1) / 2.0 * step_u
        return first_column, step_u, step_v


@dataclass(frozen=True)
class RigidTransform:
    """A pose given as parameters: translation (m) and roll, pitch, yaw (rad), R = Rz·Ry·Rx."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def check(self, name: str, max_translation: float) -> None:
        """Ranges, named as the parameter ``name`` the pose was read from."""
        for axis, value in zip("xyz", self.translation):
            check_range(f"{name}/translation/{axis}", value, -max_translation, max_translation)
        for axis, value in zip(("roll", "pitch", "yaw"), self.rpy):
            check_range(f"{name}/rpy/{axis}", value, -np.pi, np.pi)

    def matrix(self) -> np.ndarray:
        roll, pitch, yaw = self.rpy
        return make_pose(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), self.translation)
