#!/usr/bin/python3
"""rostest driver: replay of a rosbag (images + tf as record:=true writes them) through
calculation_node on the bag's clock: every image registers, at the recorded spacing."""
import os
import pathlib
import time
import unittest

import numpy as np
import rosbag
import rospy
import rostest
from sensor_msgs.msg import Image
from tf2_msgs.msg import TFMessage

from freehand_us_guide.msg import GuideStatus

from check_bad_inputs import camera_transform, image


class ReplayBagTest(unittest.TestCase):
    def test_bag_plays_through_the_product(self):
        path = pathlib.Path(rospy.get_param("~bag"))
        path.parent.mkdir(parents=True, exist_ok=True)
        count, period, start = 25, 0.08, 1000.0
        partial = path.with_name("partial_" + path.name)
        with rosbag.Bag(str(partial), "w") as bag:
            for k in range(count):
                stamp = rospy.Time.from_sec(start + k * period)
                transform = camera_transform(stamp, x=0.002 * k)
                bag.write("/tf", TFMessage(transforms=[transform]), stamp)
                bag.write("/us/image", image(stamp, value=30 + k), stamp + rospy.Duration(0.001))
        received, status = [], [None]
        rospy.Subscriber("/us/image", Image, lambda m: received.append(m.header.stamp.to_sec()), queue_size=100)
        rospy.Subscriber("/guide/status", GuideStatus, lambda s: status.__setitem__(0, s), queue_size=10)
        time.sleep(1.0)
        os.replace(partial, path)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and (status[0] is None or status[0].images_registered < count):
            time.sleep(0.1)
        path.unlink()
        self.assertIsNotNone(status[0], "no /guide/status")
        drops = dict(zip(status[0].drop_reasons, status[0].drop_counts))
        intervals = np.diff(received)
        print(f"bag of {count} images: registered {status[0].images_registered}, drops {drops}; stamps "
              f"{received[0] if received else None} … , intervals {intervals.min():.3f} … {intervals.max():.3f} s")
        self.assertEqual(status[0].images_registered, count, f"drops {drops}")
        self.assertEqual(sum(drops.values()), 0)
        np.testing.assert_allclose(received, start + period * np.arange(count), atol=1e-6)


if __name__ == "__main__":
    rospy.init_node("check_replay_bag")
    rostest.rosrun("freehand_us_guide", "replay_bag", ReplayBagTest)
