#!/usr/bin/python3
"""rostest driver: tcp_stream with the Python sender from examples/ — frames arrive whole, are
stamped at their first byte and register in calculation_node; then 1,000 malformed frames
(truncated, wrong sizes, oversized, bad headers, stalled senders), each counted, never fatal."""
import hashlib
import socket
import struct
import sys
import threading
import time
import unittest

import numpy as np
import rospy
import rostest
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import Image

from freehand_us_guide.msg import GuideStatus

from spine_common import PACKAGE

sys.path.insert(0, str(PACKAGE / "examples"))
import tcp_sender  # noqa: E402  (the shipped example, as a scanner would run it)

ROWS, COLUMNS, SPACING = 300, 256, 2.0e-4


def upright_camera(stamp):
    """map → camera_link with the probe upright at (0, 0, −0.10) (mount: Rz(−90°) and offset)."""
    message = TransformStamped()
    message.header.stamp, message.header.frame_id, message.child_frame_id = stamp, "map", "camera_link"
    offset = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]) @ np.array([-0.0398, -0.0175, -0.1065])
    message.transform.translation.x, message.transform.translation.y, message.transform.translation.z = \
        np.array([0.0, 0.0, -0.10]) - offset
    message.transform.rotation.z = message.transform.rotation.w = np.sqrt(0.5)
    return message


class TcpStreamTest(unittest.TestCase):
    def setUp(self):
        self.port = rospy.get_param("~port")
        self.stall = rospy.get_param("~stall_timeout")
        self.received, self.status, self.diagnostics = [], None, {}
        self.image_sub = rospy.Subscriber("/us/image", Image, self.received.append, queue_size=200,
                                          buff_size=2 ** 24)
        rospy.Subscriber("/guide/status", GuideStatus, lambda s: setattr(self, "status", s), queue_size=10)
        rospy.Subscriber("/diagnostics", DiagnosticArray, self._on_diagnostics, queue_size=20)
        self.broadcaster = tf2_ros.TransformBroadcaster()
        self.stop = False
        threading.Thread(target=self._track, daemon=True).start()
        rospy.wait_for_service("/guide/confirm_path", timeout=30.0)
        deadline = time.monotonic() + 30.0          # tcp_stream's publisher must be connected to us
        while self.image_sub.get_num_connections() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)

    def tearDown(self):
        self.stop = True

    def _track(self):
        while not self.stop and not rospy.is_shutdown():
            self.broadcaster.sendTransform(upright_camera(rospy.Time.now()))
            time.sleep(0.01)

    def _on_diagnostics(self, array):
        for status in array.status:
            if status.name.startswith("tcp_stream"):
                self.diagnostics = {v.key: v.value for v in status.values}

    def wait(self, condition, timeout):
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.05)
        return condition()

    def connect(self):
        deadline = time.monotonic() + 20.0
        while True:
            try:
                return socket.create_connection(("127.0.0.1", self.port), timeout=5.0)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def send_valid(self, count, first_number, rng):
        sent = []
        with self.connect() as sock:
            for number in range(first_number, first_number + count):
                depth = np.arange(ROWS)[:, None]
                image = np.clip(40 + 30 * np.sin(depth / 9.0) + rng.normal(0, 12, (ROWS, COLUMNS)), 0, 255)
                image = image.astype(np.uint8)
                first, last = tcp_sender.send_frame(sock, image, number, (SPACING, SPACING), piece=8192, pause=0.01)
                sent.append((hashlib.sha1(image.tobytes()).hexdigest(), first, last))
                time.sleep(0.05)
        return sent

    def malformed(self, kind, index):
        """One malformed frame on its own connection; the reason tcp_stream must count."""
        good = struct.pack("<4sHHIIIffI", b"FUSF", 1, 1, ROWS, COLUMNS, index, SPACING, SPACING, ROWS * COLUMNS)
        with self.connect() as sock:
            if kind == "truncated_header":
                sock.sendall(good[:1 + index % 31])
                return "truncated"
            if kind == "truncated_payload":
                sock.sendall(good + bytes(1 + index % (ROWS * COLUMNS - 1)))
                return "truncated"
            if kind == "wrong_size":
                sock.sendall(struct.pack("<4sHHIIIffI", b"FUSF", 1, 1, ROWS, COLUMNS, index, 0, 0,
                                         ROWS * COLUMNS + 1 + index) + bytes(64))
                return "bad_size"
            if kind == "huge":
                sock.sendall(struct.pack("<4sHHIIIffI", b"FUSF", 1, 4, 60000 + index, 60000, index, 0, 0,
                                         (60000 + index) * 60000 * 8 % 2 ** 32))
                return "oversize"
            if kind == "bad_magic":
                sock.sendall(bytes([index % 256]) * 32)
                return "bad_header"
            if kind == "stall":
                sock.sendall(good + bytes(100))
                time.sleep(self.stall + 0.2)
                return "stalled"
        raise ValueError(kind)

    def test_frames_whole_stamped_at_first_byte_and_malformed_counted(self):
        rng = np.random.default_rng(0)
        count = 30
        sent = self.send_valid(count, 0, rng)
        self.assertTrue(self.wait(lambda: len(self.received) >= count, 20.0), f"{len(self.received)} of {count} frames")
        self.assertTrue(self.wait(lambda: self.status is not None and self.status.images_registered >= count, 20.0))
        delays, transfers = [], []
        for message, (digest, first, last) in zip(self.received, sent):
            self.assertEqual((message.height, message.width, message.encoding), (ROWS, COLUMNS, "mono8"))
            self.assertEqual(hashlib.sha1(bytes(message.data)).hexdigest(), digest, "frame not whole")
            delays.append(message.header.stamp.to_sec() - first)
            transfers.append(last - first)
        delays = np.array(delays)
        print(f"{len(sent)} frames: stamp − first byte sent {1e3 * delays.min():.2f} … {1e3 * delays.max():.2f} ms "
              f"(median {1e3 * np.median(delays):.2f}); transfer {1e3 * min(transfers):.0f} … "
              f"{1e3 * max(transfers):.0f} ms; registered {self.status.images_registered}")
        self.assertEqual(len(self.received), count)
        self.assertTrue(np.all(delays > -0.002) and np.all(delays < 0.015), "not stamped at the first byte")
        self.assertGreater(min(transfers), 0.05)       # the last byte came well after the stamp
        self.assertEqual(self.status.images_registered, count)

        kinds = ["truncated_header", "truncated_payload", "wrong_size", "huge", "bad_magic"]
        expected = {"truncated": 0, "bad_size": 0, "oversize": 0, "bad_header": 0, "stalled": 0}
        started = time.monotonic()
        for index in range(1000):
            expected[self.malformed(kinds[index % len(kinds)], index)] += 1
        for index in range(10):
            expected[self.malformed("stall", index)] += 1
        elapsed = time.monotonic() - started

        def counted():
            return all(self.diagnostics.get(f"dropped_{reason}") == str(n) for reason, n in expected.items())
        self.assertTrue(self.wait(counted, 20.0), f"expected {expected}, diagnostics {self.diagnostics}")
        print(f"{sum(expected.values())} malformed frames in {elapsed:.1f} s, counted {expected}")
        before = self.status.images_registered
        self.send_valid(5, count, rng)
        self.assertTrue(self.wait(lambda: self.status.images_registered >= before + 5, 20.0),
                        "tcp_stream stopped delivering after the malformed frames")
        self.assertTrue(self.wait(lambda: self.diagnostics.get("frames_published") == str(count + 5), 5.0),
                        f"diagnostics {self.diagnostics}")


if __name__ == "__main__":
    rospy.init_node("check_tcp_stream")
    rostest.rosrun("freehand_us_guide", "tcp_stream_check", TcpStreamTest)
