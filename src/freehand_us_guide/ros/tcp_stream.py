"""tcp_stream: B-mode frames streamed over TCP by a research scanner, as in the thesis's
Verasonics system (io/tcp_frames.py has the format; examples/ the scanner-side senders).

Listens on ``~host``:``~port`` (loopback unless configured). Each frame is stamped at the
arrival of its first byte (the thesis's rule: the pose then matches the acquisition, not the
end of the transfer), plus ``~time_offset``, and published whole on ``us/image`` (mono8,
``us_image``). The pose comes from the tracker on tf. A truncated, stalled, oversized or
ill-sized frame is dropped and counted by reason (the sender's connection is closed, as the
stream lost its framing); the node goes on with the next connection. State on /diagnostics.
"""
from __future__ import annotations

import collections
import socket
import threading
from dataclasses import dataclass

import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import Image

from ..config import from_mapping
from ..geometry import ImageGeometry
from ..io.tcp_frames import HEADER_SIZE, FrameError, decode_header, decode_pixels
from ..validation import check_range
from .conversions import array_to_image, diagnostics
from .params import read_config, read_probe_setup
from .sources import announce_geometry

DROP_REASONS = ("truncated", "stalled", "bad_header", "bad_size", "oversize", "too_many_senders")


class Stalled(Exception):
    pass


@dataclass(frozen=True)
class TcpStreamConfig:
    """tcp_stream's private parameters (guide.launch sets host and port)."""

    host: str = "127.0.0.1"             # address to listen on (0.0.0.0: every interface)
    port: int = 18950
    max_rows: int = 4096                # a frame of more rows or columns is dropped (bad_size)
    max_columns: int = 4096
    max_frame_bytes: int = 64 * 2 ** 20  # bytes of a frame's pixels at most (oversize)
    stall_timeout: float = 1.0          # s without a byte mid-frame (stalled)
    max_senders: int = 4                # connections at once
    time_offset: float = 0.0            # s added to each frame's arrival stamp

    def validate(self) -> None:
        check_range("port", self.port, 1, 65535)
        check_range("max_rows", self.max_rows, 8, 8192)
        check_range("max_columns", self.max_columns, 8, 8192)
        check_range("max_frame_bytes", self.max_frame_bytes, 1024, 2 ** 30)
        check_range("stall_timeout", self.stall_timeout, 0.01, 60.0)
        check_range("max_senders", self.max_senders, 1, 64)
        check_range("time_offset", self.time_offset, -5.0, 5.0)


def tcp_stream_config(params) -> TcpStreamConfig:
    """TcpStreamConfig from the node's private parameters (a plain mapping, testable without ROS)."""
    return from_mapping(TcpStreamConfig, params, "~")


class TcpStream:
    def __init__(self):
        config = read_config(tcp_stream_config)
        self.host = config.host
        self.port = config.port
        self.max_rows = config.max_rows
        self.max_columns = config.max_columns
        self.max_frame_bytes = config.max_frame_bytes
        self.stall_timeout = config.stall_timeout
        self.max_senders = config.max_senders
        self.time_offset = rospy.Duration.from_sec(config.time_offset)
        self.setup = read_probe_setup()
        self.geometry = self.setup.image
        self.drops = collections.Counter({reason: 0 for reason in DROP_REASONS})
        self.frames_published = self.frames_skipped = self.connections = 0
        self.senders = 0
        self.last_error = ""
        self.lock = threading.Lock()
        self.image_pub = rospy.Publisher("us/image", Image, queue_size=100)
        self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=5)
        rospy.Timer(rospy.Duration(0.5), self._publish_diagnostics)

    def run(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            server.bind((self.host, self.port))
        except OSError as error:
            rospy.logfatal(f"tcp_stream: cannot listen on {self.host}:{self.port} (parameters 'host', 'port'): "
                           f"{error}")
            raise SystemExit(2) from error
        server.listen(128)
        server.settimeout(0.5)
        rospy.loginfo(f"tcp_stream: listening on {self.host}:{self.port}")
        while not rospy.is_shutdown():
            try:
                connection, address = server.accept()
            except socket.timeout:
                continue
            with self.lock:
                if self.senders >= self.max_senders:
                    self._drop("too_many_senders", f"{address}: {self.senders} senders connected already")
                    connection.close()
                    continue
                self.senders += 1
                self.connections += 1
            threading.Thread(target=self._serve, args=(connection, address), daemon=True).start()
        server.close()

    def _drop(self, reason: str, detail: str) -> None:
        self.drops[reason] += 1
        self.last_error = detail
        rospy.logwarn_throttle(2.0, f"tcp_stream: dropped a frame ({reason}): {detail}")

    def _read(self, connection: socket.socket, size: int, received: bytes = b"") -> bytes:
        """Exactly ``size`` bytes; Stalled when none came for stall_timeout; ConnectionError on close."""
        chunks, count = [received], len(received)
        while count < size:
            try:
                chunk = connection.recv(min(size - count, 1 << 20))
            except socket.timeout:
                raise Stalled(f"no byte for {self.stall_timeout:.2f} s after {count} of {size}") from None
            if not chunk:
                raise ConnectionError(f"closed after {count} of {size} bytes")
            chunks.append(chunk)
            count += len(chunk)
        return b"".join(chunks)

    def _serve(self, connection: socket.socket, address) -> None:
        last_number = None
        try:
            while not rospy.is_shutdown():
                connection.settimeout(0.5)
                try:
                    first = connection.recv(HEADER_SIZE)
                except socket.timeout:
                    continue
                stamp = rospy.Time.now()                   # the first byte of the frame arrived
                if not first:
                    return                                 # the sender closed between frames
                connection.settimeout(self.stall_timeout)
                try:
                    header = decode_header(self._read(connection, HEADER_SIZE, first), self.max_rows,
                                           self.max_columns, self.max_frame_bytes)
                    payload = self._read(connection, header.payload_size)
                except FrameError as error:
                    self._drop(error.reason, f"{address}: {error}")
                    return
                except Stalled as error:
                    self._drop("stalled", f"{address}: {error}")
                    return
                except (ConnectionError, OSError) as error:
                    self._drop("truncated", f"{address}: {error}")
                    return
                if last_number is not None and header.frame_number > last_number + 1:
                    self.frames_skipped += header.frame_number - last_number - 1
                last_number = header.frame_number
                self._publish(header, decode_pixels(header, payload), stamp)
        finally:
            connection.close()
            with self.lock:
                self.senders -= 1

    def _publish(self, header, image, stamp) -> None:
        spacing_u = header.spacing_u or self.setup.image.spacing_u
        spacing_v = header.spacing_v or self.setup.image.spacing_v
        geometry = ImageGeometry(rows=header.rows, columns=header.columns, spacing_u=spacing_u, spacing_v=spacing_v,
                                 kind=self.setup.image.kind, radius=self.setup.image.radius,
                                 fan_angle=self.setup.image.fan_angle)
        with self.lock:
            if geometry != self.geometry:
                announce_geometry(geometry)
                self.geometry = geometry
            self.image_pub.publish(array_to_image(image, self.setup.frames.image, stamp + self.time_offset))
            self.frames_published += 1

    def _publish_diagnostics(self, _event=None) -> None:
        level = DiagnosticStatus.OK if self.senders else DiagnosticStatus.WARN
        values = {"connections": self.connections, "frames_published": self.frames_published,
                  "frames_skipped_by_sender": self.frames_skipped}
        values.update({f"dropped_{reason}": count for reason, count in self.drops.items()})
        values["last_error"] = self.last_error
        self.diag_pub.publish(diagnostics(f"tcp_stream: {self.host}:{self.port}", level,
                                          f"{self.senders} sender(s) connected", values, rospy.Time.now()))


def main() -> None:
    rospy.init_node("tcp_stream")
    TcpStream().run()
