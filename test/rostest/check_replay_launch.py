#!/usr/bin/python3
"""rostest driver: guide.launch source:=replay roi:=auto on a PLUS recording registers every
tracked frame and, once the initial path is confirmed, suggests the next path in that region."""
import pathlib
import shutil
import time
import unittest

import numpy as np
import rospy
import rostest

from freehand_us_guide.io.map_io import load_map
from freehand_us_guide.msg import GuideStatus, ScanPath
from freehand_us_guide.srv import ConfirmPath


class ReplayLaunchTest(unittest.TestCase):
    def setUp(self):
        self.results = pathlib.Path(rospy.get_param("~results_dir"))
        shutil.rmtree(self.results, ignore_errors=True)       # a previous run's maps prove nothing
        self.status, self.paths = None, {}
        rospy.Subscriber("/guide/status", GuideStatus, self._on_status, queue_size=10)
        rospy.Subscriber("/guide/scan_path", ScanPath, lambda m: self.paths.setdefault(m.id, m), queue_size=10)

    def _on_status(self, status):
        self.status = status

    def wait(self, condition, timeout):
        deadline = time.monotonic() + timeout        # wall time: the test runs on the replay's clock
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.2)
        return condition()

    def test_replay_registers_every_frame_and_guides_in_the_region(self):
        frames = rospy.get_param("~frames")
        self.wait(lambda: self.status is not None and self.status.images_registered >= frames,
                  rospy.get_param("~timeout"))
        self.assertIsNotNone(self.status, "no /guide/status")
        drops = dict(zip(self.status.drop_reasons, self.status.drop_counts))
        print(f"registered {self.status.images_registered} of {frames} frames, drops {drops}, "
              f"coverage {100 * self.status.coverage:.1f} %")
        self.assertEqual(self.status.images_registered, frames, f"drops {drops}")
        self.assertEqual(sum(drops.values()), 0, f"drops {drops}")
        self.assertTrue(self.wait(lambda: 0 in self.paths, 10.0), "no initial path")
        response = rospy.ServiceProxy("/guide/confirm_path", ConfirmPath)(path_id=0)
        self.assertTrue(response.success, response.message)
        self.assertTrue(self.wait(lambda: 1 in self.paths, 120.0), "no path after the initial one")
        voxel_map = load_map(self.results / "maps" / "map_after_path_000.npz")
        lo = voxel_map.origin
        hi = lo + np.asarray(voxel_map.shape) * voxel_map.voxel_size
        path = self.paths[1]
        positions = np.array([[p.position.x, p.position.y, p.position.z] for p in path.poses])
        print(f"region {np.round(lo, 4).tolist()} … {np.round(hi, 4).tolist()} m; path 1 kind {path.kind}, "
              f"{len(positions)} poses, x {positions[:, 0].min():.4f} … {positions[:, 0].max():.4f}, "
              f"y {positions[:, 1].min():.4f} … {positions[:, 1].max():.4f}, z {positions[:, 2].min():.4f} … "
              f"{positions[:, 2].max():.4f}; expected gain {path.expected_gain:.0f} voxels")
        self.assertGreater(voxel_map.coverage(), 0.0)
        self.assertGreater(path.expected_gain, 0.0)
        margin = voxel_map.voxel_size
        self.assertTrue(np.all(positions[:, :2] >= lo[:2] - margin) and np.all(positions[:, :2] <= hi[:2] + margin),
                        "the next path leaves the region of interest")
        self.assertTrue(np.all(np.abs(positions[:, 2] - hi[2]) <= 0.05), "the next path is not at the region's top")


if __name__ == "__main__":
    rospy.init_node("check_replay_launch")
    rostest.rosrun("freehand_us_guide", "replay_launch", ReplayLaunchTest)
