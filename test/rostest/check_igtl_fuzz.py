#!/usr/bin/python3
"""rostest driver: ≥ 1,000 malformed OpenIGTLink messages (bad CRC, unknown type, huge DimSize,
unparsable bodies and type names on one connection; truncated headers, bodies shorter than
their size and oversized bodies, each ending its connection) never kill igtl_bridge, and each
is counted by reason; valid frames still come through after them."""
import socket
import struct
import time
import unittest

import numpy as np
import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from freehand_us_guide.ros.venv import import_from_venv

HEADER = struct.Struct("> H 12s 20s II Q Q")


class IgtlFuzzTest(unittest.TestCase):
    def setUp(self):
        self.pyigtl = import_from_venv("pyigtl")
        from pyigtl import messages
        self.crc = messages.CRC64
        self.diagnostics, self.images = {}, []
        rospy.Subscriber("/diagnostics", DiagnosticArray, self._on_diagnostics, queue_size=20)
        self.image_sub = rospy.Subscriber("/us/image", Image, self.images.append, queue_size=50)
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", rospy.get_param("~port")))
        self.server.listen(16)
        self.server.settimeout(30.0)

    def tearDown(self):
        self.server.close()

    def _on_diagnostics(self, array):
        for status in array.status:
            if status.name.startswith("igtl_bridge"):
                self.diagnostics = {v.key: v.value for v in status.values}

    def message(self, kind, body, device="Fuzz", crc=None, size=None):
        return HEADER.pack(1, kind, device.encode(), int(time.time()), 0, len(body) if size is None else size,
                           self.crc(body) if crc is None else crc) + body

    def valid_frame(self):
        image = (np.arange(64 * 48).reshape(1, 48, 64) % 200 + 20).astype(np.uint8)
        matrix = np.diag([0.2, 0.2, 1.0, 1.0])
        stamp = time.time()
        return (self.pyigtl.TransformMessage(np.eye(4), timestamp=stamp, device_name="ProbeToReference").pack()
                + self.pyigtl.ImageMessage(image, ijk_to_world_matrix=matrix, world_coordinate_system="ras",
                                           timestamp=stamp, device_name="Image").pack())

    def malformed(self, kind, index):
        transform = self.pyigtl.TransformMessage(np.eye(4), device_name="ProbeToReference").pack()
        body = transform[58:]
        if kind == "bad_crc":
            return self.message(b"TRANSFORM", body, crc=self.crc(body) ^ (1 + index)), "bad_crc"
        if kind == "unknown_type":
            return self.message(b"FUZZ%04d" % (index % 10000), bytes(index % 97)), "unknown_type"
        if kind == "huge_dims":
            image = self.pyigtl.ImageMessage(np.zeros((1, 8, 8), np.uint8), device_name="Image").pack()[58:]
            image = image[:6] + struct.pack("> H H H", 60000, 60000, 1 + index % 100) + image[12:]
            return self.message(b"IMAGE", image, device="Image"), "malformed"
        if kind == "short_body":
            return self.message(b"TRANSFORM", body[:index % 47], device="ProbeToReference"), "malformed"
        if kind == "bad_name":
            return HEADER.pack(1, bytes([0xff, 0xfe]) + b"X" * 10, b"Fuzz", 0, 0, 4, self.crc(b"abcd")) + b"abcd", \
                "malformed"
        raise ValueError(kind)

    def accept(self):
        connection, _ = self.server.accept()
        return connection

    def wait(self, condition, timeout):
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.05)
        return condition()

    def test_malformed_messages_are_counted_and_never_fatal(self):
        expected = {"bad_crc": 0, "unknown_type": 0, "malformed": 0, "truncated": 0, "oversize": 0}
        connection = self.accept()
        self.assertTrue(self.wait(lambda: self.image_sub.get_num_connections() > 0, 20.0))
        connection.sendall(self.valid_frame())
        self.assertTrue(self.wait(lambda: len(self.images) == 1, 20.0), "no image from a valid frame")
        started = time.monotonic()
        kinds = ["bad_crc", "unknown_type", "huge_dims", "short_body", "bad_name"]
        for index in range(1000):
            data, reason = self.malformed(kinds[index % len(kinds)], index)
            connection.sendall(data)
            expected[reason] += 1
        connection.sendall(self.valid_frame())
        self.assertTrue(self.wait(lambda: len(self.images) == 2, 20.0), "no image after 1,000 malformed messages")
        connection.close()
        good = self.valid_frame()
        for index in range(30):                    # each of these ends its connection
            connection = self.accept()
            if index % 3 == 0:
                connection.sendall(good[:1 + index % 57])                     # truncated header
                expected["truncated"] += 1
            elif index % 3 == 1:
                connection.sendall(good[:58 + 5])                              # body shorter than its size
                expected["truncated"] += 1
            else:
                connection.sendall(HEADER.pack(1, b"IMAGE", b"Image", 0, 0, 2 ** 40 + index, 0))   # oversize
                expected["oversize"] += 1
            time.sleep(0.05)
            connection.close()
        connection = self.accept()
        connection.sendall(self.valid_frame())
        self.assertTrue(self.wait(lambda: len(self.images) == 3, 20.0), "no image after the broken connections")
        elapsed = time.monotonic() - started

        def counted():
            return all(self.diagnostics.get(f"dropped_{reason}") == str(n) for reason, n in expected.items())
        self.assertTrue(self.wait(counted, 10.0), f"expected {expected}, diagnostics {self.diagnostics}")
        connection.close()
        print(f"{sum(expected.values())} malformed messages in {elapsed:.1f} s, counted {expected}; bridge "
              f"connections {self.diagnostics.get('connections')}, images published {len(self.images)}")
        self.assertGreaterEqual(sum(expected.values()), 1000)


if __name__ == "__main__":
    rospy.init_node("check_igtl_fuzz")
    rostest.rosrun("freehand_us_guide", "igtl_fuzz_check", IgtlFuzzTest)
