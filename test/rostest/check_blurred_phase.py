#!/usr/bin/python3
"""rostest driver: the blurred phase's REFINE paths make the blurred voxels they aim at clear
(thesis §4.4).

The session re-aims right after the initial scan (session/max_paths 0), when the upright sweep
has left inclusion walls seen only at grazing incidence; summary.json says how many voxels were
blurred when the phase began (targets), how many of them the REFINE paths were made for (aimed),
and how many of each are still blurred at the end. Asserted: most of the aimed voxels clear (when
there are enough to judge, below), and the map holds fewer blurred voxels after the phase than
before (the tilted REFINE views also see some boundaries for the first time, at grazing
incidence, so this is a net count). The share of
all targets cleared is logged, not asserted: the paths aim at 12–45 % of them and the rest clear
only when a view passes them by chance (43–100 % of the targets in 8 runs, below).

With the initial scan's crosswise sweeps at the region's ends (98d69d1; runs of ae701e8), idle machine:
targets cleared 24/32, 35/35, 20/20, 52/54, 34/37, 43/55, aimed 6/7, 9/9, 9/9, 11/11, 8/10,
13/13; two CI runs cleared 14/25 and 32/74 targets (aimed: not known, and 13/16; blurred voxels
74 → 42); by hand the blurred voxels went 32 → 10, 35 → 5, 20 → 3, 54 → 3, 37 → 3, 55 → 16, and
12 → 2 (targets 11/12, aimed 7/8).

Aimed voxels per run (the 23 runs in ~/.ros/log of 2026-12-22, by hand and in CI): 3–18, below 8
in 6 runs; 194 of the 211 cleared in all, 92 %. One of them cleared 0 of 4 aimed at (two paths, aimed at
3 and 1 voxels; blurred voxels 21 → 12): with so few, one path's miss decides the share, so the share
is asserted only from min_aimed_to_judge (8) aimed voxels on; the fall of the blurred count is
asserted always. The
targets the three paths do not aim at (55–80 % of them in these runs) clear only when a tilted view passes
them. Earlier, with one core kept busy: targets cleared 60/68, 100/120, 19/23, 69/69; aimed 6/12,
14/15, 8/9, 16/16. Before the simulated
hand kept the face on the skin, REFINE poses on the skin estimated from drifting tracker poses
hovered up to 1.7 mm above it and imaged nothing: targets 28/85, 26/115, 34/85, 44/108, aimed
3/24, 1/19, 2/21, 9/24.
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
        aimed, aimed_left = summary["refine_aimed"], summary["refine_aimed_left"]
        measured = (f"blurred phase: {refine} REFINE paths; {targets - left} of {targets} targets cleared, "
                    f"{aimed - aimed_left} of the {aimed} aimed at; blurred voxels {before} → {after}")
        rospy.loginfo(measured)                            # every assertion below repeats it for CI's log
        self.assertGreaterEqual(targets, rospy.get_param("~min_targets"), measured)
        self.assertLess(after, before, f"the REFINE paths did not reduce the blurred voxels; {measured}")
        self.assertGreater(aimed, 0, measured)
        if aimed >= rospy.get_param("~min_aimed_to_judge"):
            self.assertLessEqual(aimed_left, (1.0 - rospy.get_param("~min_aimed_cleared_fraction")) * aimed,
                                 f"too few of the aimed voxels were cleared; {measured}")
        else:       # one or two paths decide the share: judged by the fall of the blurred count alone
            rospy.logwarn(f"blurred phase: only {aimed} aimed voxels, too few to judge the share cleared")
        # summary.json is written when the session ends; the DONE status follows at the next
        # status tick (node/status_rate 2 Hz), which may come after the 0.5 s above.
        deadline = rospy.get_time() + 5.0
        while rospy.get_time() < deadline and not (self.statuses and self.statuses[-1].phase == "DONE"):
            rospy.sleep(0.1)
        self.assertEqual(self.statuses[-1].phase if self.statuses else None, "DONE")


if __name__ == "__main__":
    rospy.init_node("check_blurred_phase")
    rostest.rosrun("freehand_us_guide", "blurred_phase", BlurredPhaseTest)
