#!/usr/bin/python3
"""rostest driver: what ROS users expect beside the guide's own topics — dynamic_reconfigure of the
analysis (the next image's labels change), nav_msgs/Path, /diagnostics, the "path done" button,
the status's operator-time fields."""
import math
import threading
import unittest

import numpy as np
import rospy
import rostest
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray
from dynamic_reconfigure.client import Client
from nav_msgs.msg import Path
from sensor_msgs.msg import Image
from visualization_msgs.msg import InteractiveMarkerFeedback

from freehand_us_guide.msg import GuideStatus, ScanPath
from freehand_us_guide.operator_time import OperatorTimeConfig, path_duration
from freehand_us_guide.ros.conversions import msg_to_scan_path

from check_bad_inputs import camera_transform

ROWS, COLUMNS = 459, 394


def speckle(stamp, seed):
    """Tissue-like grey levels 20–40: no inclusion at the shipped contrast 2.4, all of it at 1.2."""
    message = Image()
    message.header.stamp, message.header.frame_id = stamp, "us_image"
    message.height, message.width, message.encoding, message.step = ROWS, COLUMNS, "mono8", COLUMNS
    message.data = np.random.default_rng(seed).integers(20, 41, (ROWS, COLUMNS), dtype=np.uint8).tobytes()
    return message


class InterfacesTest(unittest.TestCase):
    def setUp(self):
        self.lock = threading.Lock()
        self.status = None
        self.diagnostics = []
        self.scan_path = self.path = None
        rospy.Subscriber("/guide/status", GuideStatus, self._set("status"), queue_size=10)
        rospy.Subscriber("/guide/scan_path", ScanPath, self._set("scan_path"), queue_size=10)
        rospy.Subscriber("/guide/path", Path, self._set("path"), queue_size=10)
        rospy.Subscriber("/diagnostics", DiagnosticArray, self.diagnostics.append, queue_size=50)
        self.images = rospy.Publisher("/us/image", Image, queue_size=10)
        self.clicks = rospy.Publisher("/guide/path_done/feedback", InteractiveMarkerFeedback, queue_size=10)
        self.broadcaster = tf2_ros.TransformBroadcaster()
        self.wait_for(lambda: self.status is not None and self.images.get_num_connections() > 0
                      and self.clicks.get_num_connections() > 0, 30.0, "the node")

    def _set(self, name):
        def store(message):
            with self.lock:
                setattr(self, name, message)
        return store

    def wait_for(self, predicate, timeout, what):
        deadline = rospy.get_time() + timeout
        while rospy.get_time() < deadline:
            with self.lock:
                if predicate():
                    return
            rospy.sleep(0.05)
        self.fail(f"timed out waiting for {what}; status {self.status}")

    def send_image(self, x, seed):
        stamp = rospy.Time.now()
        self.broadcaster.sendTransform(camera_transform(stamp, x=x))
        rospy.sleep(0.05)
        count = self.status.images_registered
        self.images.publish(speckle(stamp, seed))
        self.wait_for(lambda: self.status.images_registered == count + 1, 10.0, "registration")

    def test_interfaces(self):
        # The suggested path also as nav_msgs/Path: the same poses.
        self.wait_for(lambda: self.scan_path is not None and self.path is not None, 10.0, "the paths")
        self.assertEqual(self.path.header.frame_id, "map")
        self.assertEqual(len(self.path.poses), len(self.scan_path.poses))
        for stamped, pose in zip(self.path.poses, self.scan_path.poses):
            self.assertAlmostEqual(stamped.pose.position.x, pose.position.x, places=9)
            self.assertAlmostEqual(stamped.pose.position.y, pose.position.y, places=9)
            self.assertAlmostEqual(stamped.pose.orientation.w, pose.orientation.w, places=9)

        # Live tuning: the next image's labels follow the new inclusion contrast.
        self.send_image(-0.03, 1)
        self.assertEqual(self.status.voxels_inclusion, 0)
        self.assertGreater(self.status.voxels_background, 0)
        analysis = Client("/calculation_node/analysis", timeout=10.0)
        answer = analysis.update_configuration({"inclusion_contrast": 1.2, "inclusion_mean_contrast": 0.0})
        self.assertEqual(answer["inclusion_contrast"], 1.2)
        self.send_image(0.03, 2)
        self.assertGreater(self.status.voxels_inclusion, 0, "the tuned contrast did not reach the next image")
        # A value that breaks the order signal_level ≤ shadow_level is refused; the old one stays.
        refused = analysis.update_configuration({"shadow_level": 0.1})
        self.assertEqual(refused["shadow_level"], 0.25)

        # Scanning-speed feedback: two images 10 mm apart within 0.1 s leave holes in a 5 mm map.
        self.wait_for(lambda: self.status.speed_warning == "", 5.0, "no speed warning (the jump above is 1 s old)")
        stamp = rospy.Time.now()
        self.broadcaster.sendTransform(camera_transform(stamp, x=0.0))
        self.broadcaster.sendTransform(camera_transform(stamp + rospy.Duration(0.05), x=0.01))
        rospy.sleep(0.05)
        self.images.publish(speckle(stamp, 3))
        self.images.publish(speckle(stamp + rospy.Duration(0.05), 4))
        self.wait_for(lambda: self.status.speed_warning.startswith("moving too fast: image planes 10.0 mm apart"),
                      5.0, "the speed warning")
        self.wait_for(lambda: self.status.speed_warning == "", 5.0, "the warning to end (hold 1 s)")

        # Node health on /diagnostics, with the counters of the status.
        def node_health():
            return [{kv.key: kv.value for kv in s.values} for d in self.diagnostics for s in d.status
                    if s.name == "calculation_node: /calculation_node"]
        self.wait_for(lambda: any(v["images_registered"] == "4" for v in node_health()), 5.0, "/diagnostics")
        values = node_health()[-1]
        self.assertEqual(values["phase"], self.status.phase)
        self.assertEqual(int(values["dropped_bad_encoding"]), 0)
        self.assertEqual(values["session_dir"], self.status.session_dir)

        # The RViz button confirms the path it stands at, once.
        path_id = self.status.current_path_id
        click = InteractiveMarkerFeedback(client_id="check_interfaces", marker_name=f"path_{path_id}",
                                          event_type=InteractiveMarkerFeedback.BUTTON_CLICK)
        self.clicks.publish(click)
        self.wait_for(lambda: self.status.paths_completed == 1, 10.0, "the click to complete the path")
        following = self.status.current_path_id
        self.assertNotEqual(following, path_id)
        # A second click on that button (gone: the server drops feedback for a marker it no
        # longer has) must not complete the path that follows.
        self.clicks.publish(click)
        rospy.sleep(2.0)
        self.assertEqual(self.status.paths_completed, 1)
        self.assertEqual(self.status.current_path_id, following)

        # Operator time: the guided path's expected duration is its own moves at the configured
        # speeds plus the transit from the probe (within the RoI: at most 0.17 m at 16 mm/s), and
        # what is still achievable is known after the first plan.
        self.wait_for(lambda: self.scan_path is not None and self.scan_path.id == following, 5.0, "the next path")
        own = path_duration(msg_to_scan_path(self.scan_path).poses, None, OperatorTimeConfig())
        self.assertGreaterEqual(self.status.path_expected_duration, own - 1e-6)
        self.assertLessEqual(self.status.path_expected_duration, own + 0.17 / 0.016)
        remaining = self.status.remaining_coverage
        self.assertFalse(math.isnan(remaining))
        self.assertGreater(remaining, 0.0)
        self.assertLessEqual(remaining, 1.0 - self.status.coverage + 1e-9)
        self.assertEqual(self.status.stop_reason, "")


if __name__ == "__main__":
    rospy.init_node("check_interfaces")
    rostest.rosrun("freehand_us_guide", "interfaces", InterfacesTest)
