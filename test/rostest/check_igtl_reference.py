#!/usr/bin/python3
"""rostest driver: igtl_bridge with image_matrix: reference — an IMAGE whose IJK→world matrix is
ImageToReference, flagged LPS, gives the probe pose on tf (converted to RAS, mm → m) and the
pixel size in probe/image, with no TRANSFORM at all."""
import time
import unittest

import numpy as np
import rospy
import rostest
import tf2_ros
from sensor_msgs.msg import Image

from freehand_us_guide.geometry import make_pose, rot_x, rot_z
from freehand_us_guide.ros.conversions import transform_to_matrix
from freehand_us_guide.ros.venv import import_from_venv

ROWS, COLUMNS, S_U, S_V = 120, 90, 0.3, 0.25        # pixels, mm


class IgtlReferenceTest(unittest.TestCase):
    def test_image_matrix_is_the_pose(self):
        pyigtl = import_from_venv("pyigtl")
        images = []
        sub = rospy.Subscriber("/us/image", Image, images.append, queue_size=20)
        buffer = tf2_ros.Buffer(cache_time=rospy.Duration(60.0))
        tf2_ros.TransformListener(buffer)
        server = pyigtl.OpenIGTLinkServer(port=rospy.get_param("~port"), local_server=True)
        deadline = time.monotonic() + 30.0
        while (not server.is_connected() or sub.get_num_connections() == 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        self.assertTrue(server.is_connected())
        sent = []
        for k in range(3):
            probe = make_pose(rot_z(0.4 * k) @ rot_x(2.8), [10.0 * k, -20.0, 35.0])   # product probe pose, mm, LPS
            matrix = np.eye(4)
            matrix[:3, 0] = probe[:3, 0] * S_U                      # columns along probe x
            matrix[:3, 1] = -probe[:3, 2] * S_V                     # rows down, against probe z
            matrix[:3, 3] = probe[:3, 3] - (COLUMNS - 1) / 2 * matrix[:3, 0]
            stamp = time.time()
            pixels = np.full((1, ROWS, COLUMNS), 40, np.uint8)
            server.send_message(pyigtl.ImageMessage(pixels, ijk_to_world_matrix=matrix, world_coordinate_system="lps",
                                                    timestamp=stamp, device_name="Image"))
            sent.append((stamp, probe))
            time.sleep(0.2)
        deadline = time.monotonic() + 10.0
        while len(images) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        server.stop()
        self.assertEqual(len(images), 3)
        lps_to_ras = np.diag([-1.0, -1.0, 1.0, 1.0])
        for message, (stamp, probe) in zip(images, sent):
            self.assertAlmostEqual(message.header.stamp.to_sec(), stamp, delta=1e-6)
            found = transform_to_matrix(buffer.lookup_transform("map", "probe", message.header.stamp,
                                                                rospy.Duration(2.0)).transform)
            expected = lps_to_ras @ probe
            expected[:3, 3] *= 1e-3
            np.testing.assert_allclose(found[:3, 3], expected[:3, 3], atol=1e-6)
            np.testing.assert_allclose(found[:3, :3], expected[:3, :3], atol=1e-5)
        geometry = rospy.get_param("/probe/image")
        print(f"3 IMAGEs (ImageToReference, LPS) → poses on tf within 1 µm; probe/image {geometry}")
        self.assertEqual((geometry["rows"], geometry["columns"]), (ROWS, COLUMNS))
        self.assertAlmostEqual(geometry["spacing_u"], S_U * 1e-3, delta=1e-9)
        self.assertAlmostEqual(geometry["spacing_v"], S_V * 1e-3, delta=1e-9)


if __name__ == "__main__":
    rospy.init_node("check_igtl_reference")
    rostest.rosrun("freehand_us_guide", "igtl_reference", IgtlReferenceTest)
