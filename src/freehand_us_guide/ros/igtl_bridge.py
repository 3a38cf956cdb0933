"""igtl_bridge: an OpenIGTLink client (PlusServer, 3D Slicer) feeding the product, and back.

In: IMAGE → ``us/image`` (mono8, ``us_image``; RGB converted to grey; stamp = the message's
timestamp + ``~time_offset``); its IJK→world matrix gives the pixel size and, with
``~image_matrix: probe``, the image-to-probe calibration (PlusServer's
``EmbeddedTransformToFrame="Probe"``), or with ``reference`` the image plane's pose itself
(``EmbeddedTransformToFrame="Reference"``). TRANSFORM ``~tracker_transform`` (ProbeToReference)
→ tf map → camera_link, mm → m (ros/sources.py explains the frames; docs/hardware.md the
LPS/RAS conventions). ``~plus_config`` takes the calibration from a PLUS device set instead.

Out (``~send_guidance``): the suggested probe pose as TRANSFORM ``TargetToReference`` (the
first pose of the current path, image-plane frame, mm), the next action as STRING
``GuideNextAction``, and every ``~map_period`` s the guidance map as IMAGE ``GuideMap``: a uint8
labelmap of the box around the known voxels (0 unknown, 1 background, 2 inclusion, 3 obstacle,
4 blurred, 5 weak; from calculation_node's ``guide/voxel_map``), IJK→reference in mm.

The protocol is pyigtl's (in ./.venv, `make deps`); io/igtl_stream.py frames it with a size
cap, CRC check and stall timeout. Bad messages are skipped and counted by reason; the
connection is re-made with back-off; the state is on ``/diagnostics``.
"""
from __future__ import annotations

import collections
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import Image, PointCloud2

from freehand_us_guide.msg import GuideStatus, ScanPath as ScanPathMsg

from ..config import from_mapping
from ..geometry import ImageGeometry, invert_pose
from ..io.igtl_stream import Closed, StreamError, read_message
from ..io.plus import read_plus_config
from ..io.tracked_frames import affine_image_pose
from ..validation import check_range
from .conversions import array_to_image, diagnostics, pose_to_matrix
from .params import read_config, read_probe_setup
from .sources import PoseSink, ReferenceToMap, announce_geometry, fatal, wait_for_subscribers
from .venv import import_from_venv

MM = 1e-3
DROP_REASONS = ("truncated", "oversize", "bad_crc", "unknown_type", "malformed", "bad_image", "bad_pose",
                "no_calibration", "ignored_device")
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
_ASCII = str.maketrans({"−": "-", "×": "x", "°": " deg", "…": "...", "→": "->", "≤": "<=", "≥": ">="})


def ascii_text(text: str) -> str:
    """pyigtl 0.3.4 cannot send non-ASCII STRINGs (encode_text catches the wrong exception), so the
    guidance texts go as ASCII: the usual symbols spelt out, anything else as '?'."""
    return text.translate(_ASCII).encode("ascii", "replace").decode("ascii")


@dataclass(frozen=True)
class IgtlBridgeConfig:
    """igtl_bridge's private parameters (config/igtl_bridge.yaml; guide.launch sets host, port and
    plus_config)."""

    host: str = "127.0.0.1"
    port: int = 18944
    image_matrix: str = "probe"                 # probe: ImageToProbe; reference: ImageToReference
    tracker_transform: str = "ProbeToReference"  # TRANSFORM device name of the probe pose
    image_devices: tuple[str, ...] = ()         # IMAGE device names taken; (): all
    time_offset: float = 0.0                    # s added to each image's timestamp
    restamp: bool = False                       # stamp on arrival instead of the sender's timestamp
    max_message_size: int = 64 * 2 ** 20        # bytes of a message body at most
    stall_timeout: float = 2.0                  # s without a byte mid-message
    reconnect_min: float = 0.1                  # s, first reconnection delay; doubles up to reconnect_max
    reconnect_max: float = 5.0
    wait_for_node: str = "calculation_node"     # connect once this node subscribes to us/image ("": anyone)
    start_timeout: float = 30.0                 # s to wait for wait_for_node before connecting anyway
    send_guidance: bool = True                  # send the suggested pose, next action and map back
    map_period: float = 5.0                     # s between GuideMap labelmaps (0: never)
    plus_config: str = ""                       # PLUS device set with the ImageToProbe calibration
    reference_to_map: ReferenceToMap = field(default_factory=ReferenceToMap)

    def validate(self) -> None:
        check_range("port", self.port, 1, 65535)
        if self.image_matrix not in ("probe", "reference"):
            raise ValueError(f"parameter 'image_matrix' = {self.image_matrix!r} must be 'probe' (the IMAGE matrix "
                             "is ImageToProbe) or 'reference' (ImageToReference)")
        check_range("time_offset", self.time_offset, -5.0, 5.0)
        check_range("max_message_size", self.max_message_size, 1024, 2 ** 30)
        check_range("stall_timeout", self.stall_timeout, 0.05, 60.0)
        check_range("reconnect_min", self.reconnect_min, 0.01, 10.0)
        check_range("reconnect_max", self.reconnect_max, self.reconnect_min, 60.0)
        check_range("start_timeout", self.start_timeout, 0.0, 600.0)
        check_range("map_period", self.map_period, 0.0, 600.0)
        self.reference_to_map.check("reference_to_map")


def igtl_bridge_config(params) -> IgtlBridgeConfig:
    """IgtlBridgeConfig from the node's private parameters (a plain mapping, testable without ROS)."""
    return from_mapping(IgtlBridgeConfig, params, "~")


class IgtlBridge:
    def __init__(self):
        try:
            self.pyigtl = import_from_venv("pyigtl")
        except ImportError as error:
            fatal(str(error))
        from pyigtl import messages
        self.messages = messages
        config = read_config(igtl_bridge_config)
        self.host = config.host
        self.port = config.port
        self.image_matrix = config.image_matrix
        self.tracker_transform = config.tracker_transform
        self.image_devices = config.image_devices
        self.time_offset = config.time_offset
        self.restamp = config.restamp
        self.max_body = config.max_message_size
        self.stall_timeout = config.stall_timeout
        self.reconnect_min = config.reconnect_min
        self.reconnect_max = config.reconnect_max
        self.wait_for_node = config.wait_for_node
        self.start_timeout = config.start_timeout
        self.send_guidance = config.send_guidance
        self.map_period = config.map_period
        self.next_map = 0.0
        self.maps_sent = 0
        self.setup = read_probe_setup()
        self.sink = PoseSink(self.setup, config.reference_to_map.matrix())
        self.map_to_reference = invert_pose(self.sink.reference_to_map)
        self.calibration = None            # product probe pose in the tracked Probe frame (m)
        self.fixed_geometry: ImageGeometry | None = None
        if config.plus_config:
            self._calibration_from_plus(config.plus_config)
        self.geometry: ImageGeometry | None = None
        self.pending = collections.deque(maxlen=500)   # tracker poses before the calibration is known
        self.drops = collections.Counter({reason: 0 for reason in DROP_REASONS})
        self.received = collections.Counter()
        self.images_published = self.poses_published = 0
        self.connections = 0
        self.connected = False
        self.last_error = ""
        self.sock: socket.socket | None = None
        self.send_lock = threading.Lock()
        self.last_action = ""
        self.image_pub = rospy.Publisher("us/image", Image, queue_size=100)
        self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=5)
        if self.send_guidance:
            rospy.Subscriber("guide/scan_path", ScanPathMsg, self._on_path, queue_size=2)
            rospy.Subscriber("guide/status", GuideStatus, self._on_status, queue_size=2)
            if self.map_period:
                rospy.Subscriber("guide/voxel_map", PointCloud2, self._on_map, queue_size=1, buff_size=2 ** 26)
        rospy.Timer(rospy.Duration(1.0), self._publish_diagnostics)

    def _calibration_from_plus(self, path: str) -> None:
        try:
            config = read_plus_config(path)
            image_to_probe = config.coordinate_definitions[(config.image_frame, "Probe")]
        except (OSError, ValueError, KeyError) as error:
            fatal(f"parameter 'plus_config' = {path!r}: no ImageToProbe calibration ({error})")
        self.plus_image_to_probe = image_to_probe
        self.calibration_source = "plus_config"

    # --- connection ----------------------------------------------------------------------------
    def run(self) -> None:
        # A server streams as soon as a client connects and a topic keeps nothing for late
        # subscribers: connect once calculation_node listens (a CI run that connected first
        # registered 19 of the spine recording's 21 frames).
        self.last_error = f"waiting for {self.wait_for_node or 'a subscriber'} on {self.image_pub.resolved_name}"
        wait_for_subscribers(self.image_pub, self.wait_for_node, self.start_timeout, "connecting")
        delay = self.reconnect_min
        while not rospy.is_shutdown():
            try:
                sock = socket.create_connection((self.host, self.port), timeout=1.0)
            except OSError as error:
                self.last_error = f"connect to {self.host}:{self.port}: {error}"
                rospy.logwarn_throttle(10.0, f"igtl_bridge: {self.last_error}; retrying (back-off up to "
                                       f"{self.reconnect_max:.1f} s)")
                time.sleep(delay)
                delay = min(self.reconnect_max, 2.0 * delay)
                continue
            delay = self.reconnect_min
            sock.settimeout(0.2)
            with self.send_lock:
                self.sock = sock
            self.connected = True
            self.connections += 1
            rospy.loginfo(f"igtl_bridge: connected to {self.host}:{self.port}")
            try:
                self._serve(sock)
            finally:
                with self.send_lock:
                    self.sock = None
                self.connected = False
                sock.close()
            if not rospy.is_shutdown():
                time.sleep(self.reconnect_min)

    def _serve(self, sock: socket.socket) -> None:
        while not rospy.is_shutdown():
            try:
                message, fields = read_message(sock, self.messages, self.max_body, self.stall_timeout)
            except socket.timeout:
                continue
            except Closed:
                self.last_error = "server closed the connection"
                rospy.logwarn(f"igtl_bridge: {self.last_error}")
                return
            except StreamError as error:
                self._drop(error.reason, str(error))
                if error.fatal:
                    return
                continue
            except OSError as error:
                self.last_error = f"socket: {error}"
                rospy.logwarn(f"igtl_bridge: {self.last_error}")
                return
            self.received[fields["message_type"]] += 1
            try:
                self._handle(message, fields)
            except (ValueError, TypeError, IndexError, np.linalg.LinAlgError) as error:
                self._drop("malformed", f"{fields['message_type']} '{fields['device_name']}': {error}")

    def _drop(self, reason: str, detail: str) -> None:
        self.drops[reason] += 1
        self.last_error = detail
        rospy.logwarn_throttle(2.0, f"igtl_bridge: skipped a message ({reason}): {detail}")

    # --- in ------------------------------------------------------------------------------------
    def _stamp(self, fields, offset: float = 0.0) -> rospy.Time:
        seconds = time.time() if self.restamp else float(fields["timestamp"])
        return rospy.Time.from_sec(max(0.0, seconds + offset))

    def _handle(self, message, fields) -> None:
        kind = fields["message_type"]
        if kind == "TRANSFORM":
            if message.device_name != self.tracker_transform:
                self.drops["ignored_device"] += 1
                return
            matrix = np.asarray(message.matrix, dtype=float)
            if not np.all(np.isfinite(matrix)) or abs(np.linalg.det(matrix[:3, :3])) < 1e-6:
                self._drop("bad_pose", f"TRANSFORM '{message.device_name}' is not a finite rigid transform")
                return
            probe_to_reference = np.diag([MM, MM, MM, 1.0]) @ matrix @ np.diag([1e3, 1e3, 1e3, 1.0])
            self.pending.append((probe_to_reference, self._stamp(fields)))
            self._flush_poses()
        elif kind == "IMAGE":
            if self.image_devices and message.device_name not in self.image_devices:
                self.drops["ignored_device"] += 1
                return
            self._handle_image(message, fields)
        else:
            self.drops["ignored_device"] += 1

    def _flush_poses(self) -> None:
        if self.image_matrix == "reference" or self.calibration is None:
            return
        while self.pending:
            probe_to_reference, stamp = self.pending.popleft()
            self.sink.publish(probe_to_reference @ self.calibration, stamp)
            self.poses_published += 1

    def _handle_image(self, message, fields) -> None:
        pixels = np.asarray(message.image)
        if pixels.ndim == 4:
            if pixels.shape[3] not in (1, 3, 4):
                self._drop("bad_image", f"{pixels.shape[3]} components per pixel (1, 3 or 4 taken)")
                return
        if pixels.ndim not in (3, 4) or pixels.shape[0] != 1:
            self._drop("bad_image", f"IMAGE of shape {pixels.shape}: one 2-D frame expected")
            return
        if pixels.dtype != np.uint8:
            self._drop("bad_image", f"pixel type {pixels.dtype}: 8-bit B-mode expected")
            return
        frame = pixels[0]
        if frame.ndim == 3:
            if frame.shape[2] == 1:
                frame = frame[..., 0]
            else:
                luma = frame[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
                frame = np.clip(np.rint(luma), 0, 255).astype(np.uint8)
        rows, columns = frame.shape
        if rows < 8 or columns < 8 or rows > 8192 or columns > 8192:
            self._drop("bad_image", f"{rows}×{columns} pixels (8 … 8192 per side)")
            return
        matrix = np.asarray(message.ijk_to_world_matrix, dtype=float)
        if hasattr(self, "plus_image_to_probe"):
            affine = self.plus_image_to_probe
        else:
            affine = np.diag([MM, MM, MM, 1.0]) @ matrix
            if self.image_matrix == "reference" and message.world_coordinate_system == "lps":
                affine = LPS_TO_RAS @ affine
        try:
            pose, s_u, s_v, skew = affine_image_pose(affine, columns)
        except ValueError as error:
            self._drop("no_calibration", f"IMAGE '{message.device_name}' matrix: {error}")
            return
        geometry = ImageGeometry(rows=rows, columns=columns, spacing_u=s_u, spacing_v=s_v)
        if geometry != self.geometry:
            if self.geometry is not None and (rows, columns) == (self.geometry.rows, self.geometry.columns) \
                    and np.allclose([s_u, s_v], [self.geometry.spacing_u, self.geometry.spacing_v], rtol=1e-4):
                geometry = self.geometry          # float32 noise in the matrix: keep the announced one
            else:
                announce_geometry(geometry)
                self.geometry = geometry
        stamp = self._stamp(fields, self.time_offset)
        if self.image_matrix == "reference" and not hasattr(self, "plus_image_to_probe"):
            self.sink.publish(pose, stamp)
            self.poses_published += 1
        elif self.calibration is None or not np.allclose(self.calibration, pose, atol=1e-4):
            if self.calibration is not None:
                rospy.logwarn("igtl_bridge: the image-to-probe calibration changed")
            self.calibration = pose
            self._flush_poses()
        self.image_pub.publish(array_to_image(frame, self.setup.frames.image, stamp))
        self.images_published += 1

    # --- out -----------------------------------------------------------------------------------
    def _send(self, message) -> None:
        with self.send_lock:
            if self.sock is None:
                return
            try:
                self.sock.sendall(message.pack())
            except (OSError, ValueError) as error:
                self.last_error = f"send: {error}"
                rospy.logwarn_throttle(5.0, f"igtl_bridge: could not send {message.device_name}: {error}")

    def _on_path(self, path: ScanPathMsg) -> None:
        if not path.poses:
            return
        target = self.map_to_reference @ pose_to_matrix(path.poses[0])
        target[:3, 3] /= MM
        self._send(self.messages.TransformMessage(target, device_name="TargetToReference"))
        self._send(self.messages.StringMessage(ascii_text(path.description), device_name="GuidePath"))

    def _on_status(self, status: GuideStatus) -> None:
        if status.next_action != self.last_action:
            self.last_action = status.next_action
            self._send(self.messages.StringMessage(ascii_text(status.next_action), device_name="GuideNextAction"))

    def _on_map(self, cloud: PointCloud2) -> None:
        now = time.monotonic()
        if now < self.next_map or self.sock is None:
            return
        self.next_map = now + self.map_period
        offsets = {f.name: f.offset for f in cloud.fields}
        names = ("x", "y", "z", "label")
        count = cloud.width * cloud.height
        if not set(names) <= offsets.keys() or count == 0:
            return
        dtype = np.dtype({"names": list(names), "formats": [np.float32] * 4,
                          "offsets": [offsets[n] for n in names], "itemsize": cloud.point_step})
        raw = np.frombuffer(cloud.data, dtype=dtype, count=count)
        points = np.stack([raw[n] for n in "xyz"], axis=1).astype(float)
        steps = [np.diff(np.unique(np.round(points[:, a], 6))) for a in range(3)]
        steps = np.concatenate([s[s > 1e-6] for s in steps])
        if steps.size == 0:
            return                                  # one voxel: its size is unknown
        voxel = float(steps.min())
        low = points.min(axis=0)
        index = np.rint((points - low) / voxel).astype(np.int64)
        shape = index.max(axis=0) + 1
        if np.prod(shape) > 50_000_000:
            rospy.logwarn_throttle(30.0, f"igtl_bridge: guidance map of {shape.tolist()} voxels not sent")
            return
        labels = np.zeros(shape[::-1], dtype=np.uint8)          # OpenIGTLink (k, j, i)
        labels[index[:, 2], index[:, 1], index[:, 0]] = np.clip(raw["label"], 0, 255).astype(np.uint8)
        ijk_to_map = np.diag([voxel, voxel, voxel, 1.0])
        ijk_to_map[:3, 3] = low
        matrix = np.diag([1e3, 1e3, 1e3, 1.0]) @ self.map_to_reference @ ijk_to_map
        self._send(self.messages.ImageMessage(labels, ijk_to_world_matrix=matrix, world_coordinate_system="ras",
                                              device_name="GuideMap"))
        self.maps_sent += 1

    # --- diagnostics ---------------------------------------------------------------------------
    def _publish_diagnostics(self, _event=None) -> None:
        if self.connected:
            level, message = DiagnosticStatus.OK, "connected"
        else:
            level, message = DiagnosticStatus.ERROR, f"not connected: {self.last_error}"
        values = {"connections": self.connections, "images_published": self.images_published,
                  "poses_published": self.poses_published, "maps_sent": self.maps_sent}
        values.update({f"received_{kind}": count for kind, count in self.received.items()})
        values.update({f"dropped_{reason}": count for reason, count in self.drops.items()})
        values["last_error"] = self.last_error
        self.diag_pub.publish(diagnostics(f"igtl_bridge: {self.host}:{self.port}", level, message, values,
                                          rospy.Time.now()))


def main() -> None:
    rospy.init_node("igtl_bridge")
    IgtlBridge().run()
