"""What every image source node shares: its parameters, the image geometry it announces, and the
tracked pose it puts on tf in the product's frames.

A source knows the image plane's pose in its tracker's reference frame (PLUS ImageToReference,
an OpenIGTLink IMAGE matrix, or ProbeToReference with a calibration). The product's tree is
map → camera_link → probe → us_image with camera_link → probe the mount from config/probe.yaml,
so a source publishes map → camera_link = reference_to_map · P · mount⁻¹, which puts ``probe``
exactly at the image plane's pose P (README "Frames"; docs/hardware.md).
"""
from __future__ import annotations

import numpy as np
import rospy

from ..geometry import ImageGeometry, invert_pose, make_pose, rot_x, rot_y, rot_z
from ..io.tracked_frames import geometry_params
from ..probe import ProbeSetup, validate_image
from ..validation import check_range
from .conversions import matrix_to_transform
from .params import read_probe_setup


class ParameterError(ValueError):
    pass


def param(name: str, default, low=None, high=None, kind=None):
    """A private parameter, checked against [low, high]; on a bad value log it and exit."""
    value = rospy.get_param("~" + name, default)
    try:
        if kind is bool or isinstance(default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"parameter '~{name}' = {value!r} must be true or false")
        elif kind is str or isinstance(default, str):
            value = str(value)
        elif isinstance(default, (int, float)) and not isinstance(default, bool):
            try:
                value = type(default)(value) if kind is None else kind(value)
            except (TypeError, ValueError):
                raise ValueError(f"parameter '~{name}' = {value!r} is not a number") from None
            if low is not None:
                check_range("~" + name, value, low, high)
    except ValueError as error:
        fatal(str(error))
    return value


def fatal(message: str) -> None:
    rospy.logfatal(f"{rospy.get_name()}: {message}")
    raise SystemExit(2)


def pose_param(name: str) -> np.ndarray:
    """``~name/translation`` (m) and ``~name/rpy`` (rad) as a 4 × 4 pose; identity by default."""
    translation = rospy.get_param(f"~{name}/translation", [0.0, 0.0, 0.0])
    rpy = rospy.get_param(f"~{name}/rpy", [0.0, 0.0, 0.0])
    try:
        translation = np.asarray(translation, dtype=float).reshape(3)
        rpy = np.asarray(rpy, dtype=float).reshape(3)
        for axis, value in zip("xyz", translation):
            check_range(f"~{name}/translation/{axis}", float(value), -100.0, 100.0)
        for axis, value in zip(("roll", "pitch", "yaw"), rpy):
            check_range(f"~{name}/rpy/{axis}", float(value), -np.pi, np.pi)
    except (TypeError, ValueError) as error:
        fatal(f"parameter '~{name}': {error} (translation: 3 numbers in m, rpy: 3 angles in rad)")
    return make_pose(rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0]), translation)


def level_rotation(probe_poses: np.ndarray) -> np.ndarray:
    """The smallest rotation that turns the sweep's mean handle axis (probe z) to map +z (REP-103:
    z up, the probe pointing down into the tissue, as the planner expects)."""
    axis = np.asarray(probe_poses, dtype=float).reshape(-1, 4, 4)[:, :3, 2].mean(axis=0)
    axis /= np.linalg.norm(axis)
    up = np.array([0.0, 0.0, 1.0])
    cross, cos = np.cross(axis, up), float(np.dot(axis, up))
    if np.linalg.norm(cross) < 1e-9:
        return np.eye(4) if cos > 0 else make_pose(rot_x(np.pi), np.zeros(3))
    k = np.array([[0, -cross[2], cross[1]], [cross[2], 0, -cross[0]], [-cross[1], cross[0], 0]])
    rotation = np.eye(3) + k + k @ k * (1.0 / (1.0 + cos))
    return make_pose(rotation, np.zeros(3))


class PoseSink:
    """Turns image-plane poses (in the source's reference frame) into map → camera_link on tf."""

    def __init__(self, setup: ProbeSetup | None = None, reference_to_map: np.ndarray | None = None):
        import tf2_ros
        self.setup = setup or read_probe_setup()
        self.inverse_mount = invert_pose(self.setup.camera_to_probe.matrix())
        self.reference_to_map = np.eye(4) if reference_to_map is None else reference_to_map
        self.broadcaster = tf2_ros.TransformBroadcaster()

    def camera_pose(self, probe_pose_in_reference: np.ndarray) -> np.ndarray:
        return self.reference_to_map @ probe_pose_in_reference @ self.inverse_mount

    def transform(self, probe_pose_in_reference: np.ndarray, stamp):
        frames = self.setup.frames
        return matrix_to_transform(self.camera_pose(probe_pose_in_reference), frames.map, frames.camera, stamp)

    def publish(self, probe_pose_in_reference: np.ndarray, stamp) -> None:
        self.broadcaster.sendTransform(self.transform(probe_pose_in_reference, stamp))


def announce_geometry(geometry: ImageGeometry) -> None:
    """Set ``probe/image`` to the source's geometry before its first image: calculation_node takes
    it from there when an image does not fit the geometry it has (README "Parameters")."""
    try:
        validate_image(geometry)
    except ValueError as error:
        fatal(f"the source's image geometry is not usable: {error}")
    rospy.set_param("probe/image", geometry_params(geometry))
    rospy.loginfo(f"{rospy.get_name()}: image geometry {geometry.rows}×{geometry.columns} pixels of "
                  f"{geometry.spacing_u * 1e3:.4f} × {geometry.spacing_v * 1e3:.4f} mm (set in probe/image)")
