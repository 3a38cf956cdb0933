#!/usr/bin/python3
"""rostest driver: node/time_offset (here −0.5 s) is applied in calculation_node's tf lookup.

The probe is inside the region until t_switch and 1 m away after it. Images stamped 0.2–0.3 s
after t_switch register only if their pose is looked up 0.5 s earlier; images stamped 1.0 s
after it are dropped as pose_outside because their lookup lands after t_switch."""
import threading
import time
import unittest

import rospy
import rostest
import tf2_ros
from sensor_msgs.msg import Image

from freehand_us_guide.msg import GuideStatus

from check_bad_inputs import camera_transform, image


class TimeOffsetTest(unittest.TestCase):
    def setUp(self):
        self.status = None
        rospy.Subscriber("/guide/status", GuideStatus, lambda s: setattr(self, "status", s), queue_size=10)
        self.images = rospy.Publisher("/us/image", Image, queue_size=50)
        self.broadcaster = tf2_ros.TransformBroadcaster()
        rospy.wait_for_service("/guide/confirm_path", timeout=30.0)
        deadline = time.monotonic() + 20.0
        while self.images.get_num_connections() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)

    def wait(self, condition, timeout):
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.05)
        return condition()

    def test_pose_is_looked_up_at_stamp_plus_offset(self):
        offset = rospy.get_param("/calculation_node/node/time_offset")
        self.assertEqual(offset, -0.5)
        switch = rospy.Time.now() + rospy.Duration(1.5)
        stop = [False]

        def track():
            while not stop[0] and not rospy.is_shutdown():
                now = rospy.Time.now()
                self.broadcaster.sendTransform(camera_transform(now, x=0.0 if now < switch else 1.0))
                time.sleep(0.01)
        thread = threading.Thread(target=track, daemon=True)
        thread.start()
        self.wait(lambda: rospy.Time.now() > switch + rospy.Duration(1.2), 10.0)
        for k in range(5):      # lookup at switch − 0.3 … − 0.22: inside
            self.images.publish(image(switch + rospy.Duration(0.2 + 0.02 * k)))
        for k in range(5):      # lookup at switch + 0.5 …: 1 m away
            self.images.publish(image(switch + rospy.Duration(1.0 + 0.02 * k)))
        self.assertTrue(self.wait(lambda: self.status is not None and self.status.images_registered
                                  + dict(zip(self.status.drop_reasons, self.status.drop_counts))["pose_outside"] >= 10,
                                  15.0), f"status {self.status}")
        stop[0] = True
        drops = dict(zip(self.status.drop_reasons, self.status.drop_counts))
        print(f"time_offset {offset} s: registered {self.status.images_registered} (expected 5), drops {drops}")
        self.assertEqual(self.status.images_registered, 5)
        self.assertEqual(drops["pose_outside"], 5)
        self.assertEqual(sum(drops.values()), 5)


if __name__ == "__main__":
    rospy.init_node("check_time_offset")
    rostest.rosrun("freehand_us_guide", "time_offset", TimeOffsetTest)
