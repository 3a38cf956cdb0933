#!/usr/bin/python3
"""rostest driver: a simulated session runs to DONE with images at rate and rising coverage."""
import json
import os
import shutil
import unittest

import numpy as np
import rospy
import rostest
from sensor_msgs.msg import Image

from freehand_us_guide.io.nrrd import read_nrrd
from freehand_us_guide.msg import GuideStatus, ScanPath


def wait_for_done(test: unittest.TestCase, statuses: list) -> GuideStatus:
    """The last status once the session is DONE (within ~session_timeout s); fails the test if not."""
    deadline = rospy.get_time() + rospy.get_param("~session_timeout")
    while not rospy.is_shutdown() and rospy.get_time() < deadline:
        if statuses and statuses[-1].phase == "DONE":
            break
        rospy.sleep(0.5)
    test.assertTrue(statuses, "no /guide/status received")
    final = statuses[-1]
    test.assertEqual(final.phase, "DONE", f"phase {final.phase} at the time limit, coverage {final.coverage:.3f}")
    return final


class GuideSessionTest(unittest.TestCase):
    def setUp(self):
        self.results = rospy.get_param("~results_dir")
        shutil.rmtree(self.results, ignore_errors=True)   # a previous run's files prove nothing
        self.stamps, self.statuses, self.paths = [], [], {}
        rospy.Subscriber("/us/image", Image, lambda m: self.stamps.append(rospy.get_time()), queue_size=100)
        rospy.Subscriber("/guide/status", GuideStatus, self.statuses.append, queue_size=100)
        rospy.Subscriber("/guide/scan_path", ScanPath, lambda m: self.paths.setdefault(m.id, m), queue_size=10)

    def test_session_reaches_done(self):
        rate = rospy.get_param("~image_rate")
        final = wait_for_done(self, self.statuses)

        # Images at the configured rate: median interval within 25 % of 1/rate.
        intervals = sorted(b - a for a, b in zip(self.stamps, self.stamps[1:]))
        self.assertGreater(len(intervals), 100)
        median = intervals[len(intervals) // 2]
        self.assertAlmostEqual(median, 1.0 / rate, delta=0.25 / rate)

        coverages = [s.coverage for s in self.statuses]
        self.assertLess(coverages[0], 0.05)
        self.assertGreater(final.coverage, 0.8)
        self.assertTrue(all(b >= a - 1e-9 for a, b in zip(coverages, coverages[1:])), "coverage decreased")

        self.assertGreaterEqual(len(self.paths), 2, "fewer than 2 paths suggested")
        self.assertGreaterEqual(final.paths_completed, 2)
        self.assertEqual(final.paths_completed, final.paths_suggested)
        kinds = {p.kind for p in self.paths.values()}
        self.assertIn(ScanPath.INITIAL, kinds)
        self.assertTrue(kinds & {ScanPath.LINEAR, ScanPath.FAN}, f"no guided sweep among kinds {kinds}")
        # Results and one voxel map snapshot per completed path, for reconstruction or resuming.
        summary_path = os.path.join(self.results, "summary.json")
        deadline = rospy.get_time() + 10.0
        while not os.path.exists(summary_path) and rospy.get_time() < deadline:
            rospy.sleep(0.2)
        with open(summary_path, encoding="utf-8") as stream:
            summary = json.load(stream)
        self.assertEqual(summary["phase"], "DONE")
        self.assertAlmostEqual(summary["final_coverage"], final.coverage, delta=0.01)
        self.assertEqual(len(summary["paths"]), final.paths_suggested)
        self.assertTrue(os.path.exists(os.path.join(self.results, "coverage.png")))
        # The guidance map as a 3D Slicer labelmap: as many known voxels as the last status reported.
        labelmap = read_nrrd(os.path.join(self.results, "guidance-label.nrrd")).data
        known = final.voxels_background + final.voxels_inclusion + final.voxels_obstacle
        self.assertLessEqual(abs(int(np.count_nonzero(labelmap)) - known), 0.01 * labelmap.size)
        self.assertTrue(os.path.exists(os.path.join(self.results, "guidance-label_ColorTable.ctbl")))
        snapshots = sorted(os.listdir(os.path.join(self.results, "maps")))
        self.assertEqual(len(snapshots), final.paths_completed, snapshots)
        for path in self.paths.values():
            for pose in path.poses:
                q = pose.orientation
                self.assertAlmostEqual(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, places=6)


if __name__ == "__main__":
    rospy.init_node("check_guide_session")
    rostest.rosrun("freehand_us_guide", "guide_session", GuideSessionTest)
