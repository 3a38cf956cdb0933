"""Conversions between ROS messages and the core's numpy types, in one place."""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Transform, TransformStamped, Vector3
from nav_msgs.msg import Path
from sensor_msgs.msg import Image, PointCloud2, PointField
from std_msgs.msg import Header

from freehand_us_guide.msg import GuideStatus, ScanPath as ScanPathMsg

from ..geometry import make_pose, matrix_from_quaternion, quaternion_from_matrix
from ..scan_path import PathKind, ScanPath


class InvalidInput(ValueError):
    """An input message the node must reject; ``reason`` is the counter it goes to."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def pose_to_matrix(pose: Pose) -> np.ndarray:
    q = pose.orientation
    return make_pose(matrix_from_quaternion([q.x, q.y, q.z, q.w]), [pose.position.x, pose.position.y, pose.position.z])


def matrix_to_pose(matrix: np.ndarray) -> Pose:
    x, y, z, w = quaternion_from_matrix(matrix[:3, :3])
    return Pose(position=Point(*map(float, matrix[:3, 3])), orientation=Quaternion(x, y, z, w))


def transform_to_matrix(transform: Transform) -> np.ndarray:
    """4×4 matrix of a tf transform; raises InvalidInput for NaN/Inf or a zero quaternion."""
    t, q = transform.translation, transform.rotation
    values = np.array([t.x, t.y, t.z, q.x, q.y, q.z, q.w], dtype=float)
    if not np.all(np.isfinite(values)):
        raise InvalidInput(GuideStatus.BAD_TRANSFORM, "transform has NaN or Inf")
    if np.linalg.norm(values[3:]) < 1e-6:
        raise InvalidInput(GuideStatus.BAD_TRANSFORM, "transform has a zero quaternion")
    return make_pose(matrix_from_quaternion(values[3:]), values[:3])


def matrix_to_transform(matrix: np.ndarray, parent: str, child: str, stamp) -> TransformStamped:
    x, y, z, w = quaternion_from_matrix(matrix[:3, :3])
    message = TransformStamped()
    message.header.stamp = stamp
    message.header.frame_id = parent
    message.child_frame_id = child
    message.transform.translation = Vector3(*map(float, matrix[:3, 3]))
    message.transform.rotation = Quaternion(x, y, z, w)
    return message


GREY_ENCODINGS = ("mono8", "8UC1")
COLOUR_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}


def image_to_array(message: Image, rows: int | None = None, columns: int | None = None,
                   grey: bool = False) -> np.ndarray:
    """uint8 (rows, columns) view of a mono8 image; raises InvalidInput when it does not fit.

    ``rows``/``columns`` None accept any size. ``grey`` also accepts 8UC1 and the 8-bit colour
    encodings (rgb8, bgr8, rgba8, bgra8), converted to grey (a copy); 16-bit images stay refused.
    """
    encoding = message.encoding
    channels = 1
    if grey and encoding in COLOUR_ENCODINGS:
        channels = COLOUR_ENCODINGS[encoding]
    elif encoding != "mono8" and not (grey and encoding in GREY_ENCODINGS):
        accepted = ", ".join(GREY_ENCODINGS + tuple(COLOUR_ENCODINGS)) if grey else "mono8"
        raise InvalidInput(GuideStatus.BAD_ENCODING, f"encoding '{encoding}', expected {accepted}"
                           + (" (16-bit images are not supported)" if "16" in encoding else ""))
    if message.height == 0 or message.width == 0 or len(message.data) == 0:
        raise InvalidInput(GuideStatus.EMPTY_IMAGE, "image has no pixels")
    if rows is not None and columns is not None and (message.height, message.width) != (rows, columns):
        raise InvalidInput(GuideStatus.BAD_SIZE, f"{message.height}×{message.width}, expected {rows}×{columns}")
    if message.step < message.width * channels or len(message.data) < message.step * message.height:
        raise InvalidInput(GuideStatus.BAD_SIZE, f"step {message.step} and {len(message.data)} bytes do not fit")
    data = np.frombuffer(message.data, dtype=np.uint8, count=message.step * message.height)
    data = data.reshape(message.height, message.step)
    if channels == 1:
        return data[:, :message.width]
    pixels = data[:, :message.width * channels].reshape(message.height, message.width, channels)
    weights = np.array([0.299, 0.587, 0.114])   # ITU-R BT.601 luma, as cv2.cvtColor
    if encoding.startswith("bgr"):
        weights = weights[::-1]
    grey_image = pixels[..., :3].astype(np.float32) @ weights.astype(np.float32)
    return np.clip(np.rint(grey_image), 0, 255).astype(np.uint8)


def array_to_image(array: np.ndarray, frame_id: str, stamp) -> Image:
    message = Image()
    message.header = Header(stamp=stamp, frame_id=frame_id)
    message.height, message.width = array.shape
    message.encoding = "mono8"
    message.is_bigendian = 0
    message.step = array.shape[1]
    message.data = np.ascontiguousarray(array, dtype=np.uint8).tobytes()
    return message


def points_to_cloud(points: np.ndarray, frame_id: str, stamp) -> PointCloud2:
    """PointCloud2 with float32 x, y, z fields."""
    points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    message = PointCloud2()
    message.header = Header(stamp=stamp, frame_id=frame_id)
    message.height, message.width = 1, len(points)
    message.fields = [PointField(name, 4 * i, PointField.FLOAT32, 1) for i, name in enumerate("xyz")]
    message.is_bigendian = False
    message.point_step = 12
    message.row_step = 12 * len(points)
    message.is_dense = True
    message.data = points.tobytes()
    return message


def labelled_cloud(points: np.ndarray, labels: np.ndarray, frame_id: str, stamp) -> PointCloud2:
    """PointCloud2 with float32 x, y, z and label fields (guide/voxel_map)."""
    data = np.concatenate([np.asarray(points, dtype=np.float32).reshape(-1, 3),
                           np.asarray(labels, dtype=np.float32).reshape(-1, 1)], axis=1)
    message = points_to_cloud(np.zeros((0, 3)), frame_id, stamp)
    message.width = len(data)
    message.fields.append(PointField("label", 12, PointField.FLOAT32, 1))
    message.point_step, message.row_step = 16, 16 * len(data)
    message.data = np.ascontiguousarray(data).tobytes()
    return message


def cloud_to_points(message: PointCloud2) -> np.ndarray:
    """(n, 3) float array of the x, y, z fields of a PointCloud2 (float32 fields)."""
    offsets = {field.name: field.offset for field in message.fields}
    if not {"x", "y", "z"} <= offsets.keys():
        raise InvalidInput("bad_cloud", "cloud needs x, y and z fields")
    dtype = np.dtype({"names": list("xyz"), "formats": [np.float32] * 3,
                      "offsets": [offsets[c] for c in "xyz"], "itemsize": message.point_step})
    raw = np.frombuffer(message.data, dtype=dtype, count=message.width * message.height)
    return np.stack([raw[c] for c in "xyz"], axis=1).astype(float)


def scan_path_to_msg(path: ScanPath, frame_id: str, stamp) -> ScanPathMsg:
    return ScanPathMsg(header=Header(stamp=stamp, frame_id=frame_id), id=path.id, kind=int(path.kind),
                       poses=[matrix_to_pose(p) for p in path.poses], anchor=matrix_to_pose(path.anchor),
                       expected_gain=float(path.expected_gain), description=path.description)


def scan_path_to_path(path: ScanPath, frame_id: str, stamp) -> Path:
    """The path's probe poses as nav_msgs/Path, for tools that draw or follow a standard path."""
    header = Header(stamp=stamp, frame_id=frame_id)
    return Path(header=header, poses=[PoseStamped(header=header, pose=matrix_to_pose(p)) for p in path.poses])


MAX_PATH_POSES = 10_000     # a 0.5 mm INITIAL scan of the default region has 720; following 10,000 takes ≈ 1 s
MAX_PATH_DISTANCE = 1000.0  # m from the map origin, as far as the B-mode simulator renders
# |‖q‖ − 1| accepted in a pose or transform: tf2 refuses 1e-5 on the squared norm; a float32 tracker is within 1e-7.
QUATERNION_TOLERANCE = 1e-3


def _checked_pose(pose: Pose, what: str) -> np.ndarray:
    p, q = pose.position, pose.orientation
    values = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=float)
    if not np.all(np.isfinite(values)):
        raise InvalidInput("bad_pose", f"{what} has NaN or Inf")
    norm = float(np.linalg.norm(values[3:]))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise InvalidInput("bad_pose", f"{what}: quaternion norm {norm:.6g}, not 1")
    if float(np.linalg.norm(values[:3])) > MAX_PATH_DISTANCE:
        raise InvalidInput("bad_pose", f"{what} is more than {MAX_PATH_DISTANCE:.0f} m from the map origin")
    return make_pose(matrix_from_quaternion(values[3:]), values[:3])


def msg_to_scan_path(message: ScanPathMsg) -> ScanPath:
    """The core's ScanPath of a guide/scan_path message; InvalidInput (``bad_kind``,
    ``too_many_poses``, ``bad_pose``) for one that no operator could follow: an unknown kind,
    more than MAX_PATH_POSES poses, a pose (or the anchor) with NaN/Inf, a quaternion that is not
    unit (zero included) or a position beyond MAX_PATH_DISTANCE."""
    if message.kind not in {int(kind) for kind in PathKind}:
        raise InvalidInput("bad_kind", f"path {message.id}: kind {message.kind} is none of "
                                       f"{', '.join(f'{k.name} ({int(k)})' for k in PathKind)}")
    if len(message.poses) > MAX_PATH_POSES:
        raise InvalidInput("too_many_poses", f"path {message.id}: {len(message.poses)} poses, at most "
                                             f"{MAX_PATH_POSES}")
    poses = [_checked_pose(p, f"path {message.id} pose {i}") for i, p in enumerate(message.poses)]
    return ScanPath(id=message.id, kind=PathKind(message.kind), poses=np.array(poses).reshape(-1, 4, 4),
                    anchor=_checked_pose(message.anchor, f"path {message.id} anchor"),
                    expected_gain=message.expected_gain, description=message.description)


def scan_plane_estimates(response) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """EstimateScanPlane's answer as arrays: valid (n,), inner normals and skin points (n, 3), probe poses (n, 4, 4)."""
    return (np.array(response.valid, dtype=bool),
            np.array([[v.x, v.y, v.z] for v in response.inner_normal], dtype=float).reshape(-1, 3),
            np.array([[p.x, p.y, p.z] for p in response.skin_point], dtype=float).reshape(-1, 3),
            np.array([pose_to_matrix(p) for p in response.probe_pose], dtype=float).reshape(-1, 4, 4))


def diagnostics(name: str, level: int, message: str, values: dict, stamp) -> DiagnosticArray:
    """One device's state for /diagnostics: its counters as key-value pairs (hardware id = the
    part of ``name`` after ': ', the address)."""
    status = DiagnosticStatus(name=name, hardware_id=name.split(": ", 1)[-1], level=level, message=message,
                              values=[KeyValue(key, str(value)) for key, value in values.items()])
    array = DiagnosticArray(status=[status])
    array.header.stamp = stamp
    return array
