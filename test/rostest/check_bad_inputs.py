#!/usr/bin/python3
"""rostest driver: bad images and poses are dropped with a counter by reason; good ones register."""
import math
import unittest

import numpy as np
import rospy
import rostest
import tf2_ros
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import Image
from tf2_msgs.msg import TFMessage

from freehand_us_guide.msg import GuideStatus
from freehand_us_guide.srv import ConfirmPath

ROWS, COLUMNS = 459, 394


def camera_transform(stamp, x=0.0, y=0.0, z=-0.10, nan=False):
    """map → camera_link such that the probe stands upright at (x, y, z) (mount: Rz(−90°), offset)."""
    message = TransformStamped()
    message.header.stamp, message.header.frame_id, message.child_frame_id = stamp, "map", "camera_link"
    # camera = probe · inverse(mount); mount rotation Rz(−90°) → camera yaw +90°.
    offset = np.array([-0.0398, -0.0175, -0.1065])
    rotated = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]) @ offset       # Rz(+90°) · offset
    position = np.array([x, y, z]) - rotated
    message.transform.translation.x, message.transform.translation.y, message.transform.translation.z = position
    message.transform.rotation.z, message.transform.rotation.w = math.sin(math.pi / 4), math.cos(math.pi / 4)
    if nan:
        message.transform.translation.x = float("nan")
    return message


def image(stamp, encoding="mono8", rows=ROWS, columns=COLUMNS, frame="us_image", value=30):
    message = Image()
    message.header.stamp, message.header.frame_id = stamp, frame
    message.height, message.width, message.encoding = rows, columns, encoding
    bytes_per_pixel = 3 if encoding == "rgb8" else 1
    message.step = columns * bytes_per_pixel
    message.data = bytes([value]) * (rows * columns * bytes_per_pixel)
    return message


class BadInputTest(unittest.TestCase):
    def setUp(self):
        self.statuses = []
        rospy.Subscriber("/guide/status", GuideStatus, self.statuses.append, queue_size=50)
        self.images = rospy.Publisher("/us/image", Image, queue_size=50)
        self.tf = rospy.Publisher("/tf", TFMessage, queue_size=50)
        self.broadcaster = tf2_ros.TransformBroadcaster()
        rospy.wait_for_service("/guide/confirm_path", timeout=30.0)
        deadline = rospy.get_time() + 20.0
        while self.images.get_num_connections() == 0 and rospy.get_time() < deadline:
            rospy.sleep(0.1)

    def drops(self):
        status = self.statuses[-1]
        return dict(zip(status.drop_reasons, status.drop_counts))

    def wait_for(self, predicate, timeout=10.0):
        deadline = rospy.get_time() + timeout
        while rospy.get_time() < deadline:
            if self.statuses and predicate(self.statuses[-1]):
                return True
            rospy.sleep(0.1)
        return False

    def publish_pose_and_image(self, **image_args):
        stamp = rospy.Time.now()
        self.broadcaster.sendTransform(camera_transform(stamp))
        rospy.sleep(0.05)
        self.images.publish(image(stamp, **image_args))
        rospy.sleep(0.1)
        return stamp

    def test_each_bad_input_is_counted_and_good_ones_register(self):
        self.assertTrue(self.wait_for(lambda s: True, 15.0), "no status from calculation_node")
        self.publish_pose_and_image()
        self.assertTrue(self.wait_for(lambda s: s.images_registered == 1), "a good image was not registered")

        self.publish_pose_and_image(encoding="rgb8")
        self.publish_pose_and_image(rows=100)
        self.publish_pose_and_image(rows=0, columns=0)
        self.publish_pose_and_image(frame="camera_link")
        self.publish_pose_and_image(value=0)                       # dark: the probe is lifted
        old = rospy.Time.now() - rospy.Duration(5.0)
        self.images.publish(image(old))                             # before the last registered stamp
        rospy.sleep(0.1)

        # A NaN pose on /tf is rejected before it reaches the buffer.
        stamp = rospy.Time.now()
        self.tf.publish(TFMessage(transforms=[camera_transform(stamp, nan=True)]))
        rospy.sleep(0.1)
        # A pose far from the region of interest.
        stamp = rospy.Time.now()
        self.broadcaster.sendTransform(camera_transform(stamp, x=1.0))
        rospy.sleep(0.05)
        self.images.publish(image(stamp))
        rospy.sleep(0.2)
        # No tf ever arrives for this stamp (newer than any transform): dropped after tf_timeout.
        self.images.publish(image(rospy.Time.now() + rospy.Duration(0.3)))

        expected = {"bad_encoding": 1, "bad_size": 1, "empty_image": 1, "bad_frame": 1, "no_contact": 1,
                    "out_of_order": 1, "bad_transform": 1, "pose_outside": 1, "no_tf": 1}
        ok = self.wait_for(lambda s: all(dict(zip(s.drop_reasons, s.drop_counts)).get(k, 0) >= v
                                         for k, v in expected.items()), 15.0)
        self.assertTrue(ok, f"drop counters {self.drops()}")
        for reason, count in expected.items():
            self.assertEqual(self.drops()[reason], count, reason)

        # Still alive and still registering.
        self.publish_pose_and_image()
        self.assertTrue(self.wait_for(lambda s: s.images_registered == 2), "node stopped registering")
        answer = rospy.ServiceProxy("/guide/confirm_path", ConfirmPath)(
            path_id=self.statuses[-1].current_path_id)
        self.assertTrue(answer.success, answer.message)
        self.assertTrue(self.wait_for(lambda s: s.paths_completed == 1 and s.paths_suggested >= 1))
        again = rospy.ServiceProxy("/guide/confirm_path", ConfirmPath)(path_id=0)   # the same press again
        self.assertFalse(again.success, again.message)
        self.assertIn("already completed", again.message)
        self.assertTrue(self.wait_for(lambda s: s.paths_completed == 1
                                      and dict(zip(s.drop_reasons, s.drop_counts))["stale_confirm"] == 1))


if __name__ == "__main__":
    rospy.init_node("check_bad_inputs")
    rostest.rosrun("freehand_us_guide", "bad_inputs", BadInputTest)
