"""What every image source node shares: the pose parameter ``reference_to_map``, the image
geometry it announces, and the tracked pose it puts on tf in the product's frames.

Each source node reads its private parameters into a dataclass of its own (``IgtlBridgeConfig``,
``ReplayConfig``, ``VideoSourceConfig``, ``TcpStreamConfig``) with config.from_mapping through
ros/params.read_config: a value of the wrong type or shape, or an unknown key, is one line naming
the parameter and exit 2, and the ranges are the dataclass's ``validate()``.

A source knows the image plane's pose in its tracker's reference frame (PLUS ImageToReference,
an OpenIGTLink IMAGE matrix, or ProbeToReference with a calibration). The product's tree is
map → camera_link → probe → us_image with camera_link → probe the mount from config/probe.yaml,
so a source publishes map → camera_link = reference_to_map · P · mount⁻¹, which puts ``probe``
exactly at the image plane's pose P (README "Frames"; docs/hardware.md).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import rospy

from ..geometry import ImageGeometry, RigidTransform, invert_pose, make_pose, rot_x
from ..io.tracked_frames import geometry_params
from ..probe import ProbeSetup, validate_image
from .conversions import matrix_to_transform
from .params import read_probe_setup


@dataclass(frozen=True)
class ReferenceToMap(RigidTransform):
    """``reference_to_map``: map ← the source's reference frame (REP-103: make map z up)."""

    def check(self, name: str, max_translation: float = 100.0) -> None:
        super().check(name, max_translation)


def fatal(message: str) -> None:
    """Log ``message`` (one line, naming what is wrong) and exit 2, as ros/params.read_config does."""
    rospy.logfatal(f"{rospy.get_name()}: {message}")
    raise SystemExit(2)


def wait_for_subscribers(publisher: rospy.Publisher, node: str, timeout: float, what: str) -> None:
    """Wait (up to ``timeout`` s) until ``node`` ("": anyone) subscribes to ``publisher``'s topic and
    every subscriber the master knows is connected, so that no frame goes out before
    calculation_node listens (a topic keeps nothing for late subscribers); warn and go on
    (``what``) on timeout."""
    import rosgraph
    topic = publisher.resolved_name
    wanted = rospy.resolve_name(node) if node else ""
    master = rosgraph.Master(rospy.get_name())
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not rospy.is_shutdown():
        try:
            subscribers = dict(master.getSystemState()[1]).get(topic, [])
        except (OSError, rosgraph.MasterException):
            subscribers = []
        if subscribers and (not wanted or wanted in subscribers) \
                and publisher.get_num_connections() >= len(subscribers):
            return
        time.sleep(0.05)
    if not rospy.is_shutdown():
        rospy.logwarn(f"{rospy.get_name()}: {wanted or 'nobody'} did not subscribe to {topic} within "
                      f"{timeout:.0f} s; {what} anyway")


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
