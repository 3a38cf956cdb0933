#!/usr/bin/python3
"""rostest driver: the blurred phase's REFINE paths make the blurred voxels they aim at clear
(thesis §4.4).

The session re-aims right after the initial scan (session/max_paths 0), when the upright sweep
has left inclusion walls seen only at grazing incidence; summary.json says how many blurred
voxels the phase aimed at and how many of them are still blurred at the end. The map's total
is not asserted here: with a fifth of the region still unknown, the tilted REFINE views also
see boundaries for the first time, some at grazing incidence (18 targets, 17 cleared, 58
blurred at the end in one run; 47 targets, 45 cleared, 4 at the end in another).
"""
import json
import os
import shutil
import unittest

import rospy
import rostest

from freehand_us_guide.msg import GuideStatus, ScanPath


class BlurredPhaseTest(unittest.TestCase):
    def setUp(self):
        self.results = rospy.get_param("~results_dir")
        shutil.rmtree(self.results, ignore_errors=True)   # a previous run's files prove nothing
        self.statuses, self.paths = [], {}
        rospy.Subscriber("/guide/status", GuideStatus, self.statuses.append, queue_size=100)
        rospy.Subscriber("/guide/scan_path", ScanPath, lambda m: self.paths.setdefault(m.id, m), queue_size=10)

    def test_refine_paths_clear_blurred_voxels(self):
        summary_path = os.path.join(self.results, "summary.json")
        deadline = rospy.get_time() + rospy.get_param("~session_timeout")
        while not rospy.is_shutdown() and rospy.get_time() < deadline and not os.path.exists(summary_path):
            rospy.sleep(0.5)
        self.assertTrue(os.path.exists(summary_path), "the session did not finish in time")
        rospy.sleep(0.5)                                   # the file is written in one go; let it close
        with open(summary_path, encoding="utf-8") as stream:
            summary = json.load(stream)
        self.assertEqual(summary["phase"], "DONE")
        kinds = [p.kind for p in sorted(self.paths.values(), key=lambda p: p.id)]
        self.assertEqual(kinds[0], ScanPath.INITIAL)
        self.assertNotIn(ScanPath.LINEAR, kinds)          # max_paths 0: no guided sweep
        self.assertNotIn(ScanPath.FAN, kinds)
        refine = kinds.count(ScanPath.REFINE)
        self.assertGreaterEqual(refine, 1, "no REFINE path: no blurred voxel got a usable scan plane")
        targets, left = summary["refine_targets"], summary["refine_targets_left"]
        before, after = summary["before_refine"]["blurred"], summary["voxel_counts"]["blurred"]
        rospy.loginfo(f"blurred phase: {refine} REFINE paths; {targets - left} of {targets} targets cleared; "
                      f"blurred voxels {before} → {after}")
        self.assertGreaterEqual(targets, rospy.get_param("~min_targets"))
        self.assertLessEqual(left, (1.0 - rospy.get_param("~min_cleared_fraction")) * targets,
                             f"only {targets - left} of {targets} blurred voxels aimed at were cleared")
        self.assertTrue(self.statuses and self.statuses[-1].phase == "DONE")


if __name__ == "__main__":
    rospy.init_node("check_blurred_phase")
    rostest.rosrun("freehand_us_guide", "blurred_phase", BlurredPhaseTest)
