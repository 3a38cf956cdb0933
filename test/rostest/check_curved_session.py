#!/usr/bin/python3
"""rostest driver: a simulated session on a curved phantom reaches DONE, covers the reachable
voxels (the evaluation's ground truth) and publishes a skin estimate that lies on the phantom's skin."""
import pathlib
import shutil
import unittest

import numpy as np
import rospkg
import rospy
import rostest
import yaml
from sensor_msgs.msg import PointCloud2

from freehand_us_guide.evaluation import metrics, runner
from freehand_us_guide.io.map_io import load_map
from freehand_us_guide.msg import GuideStatus
from freehand_us_guide.ros.conversions import cloud_to_points
from freehand_us_guide.simulation.phantom import load_phantom

from check_guide_session import wait_for_done


class CurvedSessionTest(unittest.TestCase):
    def setUp(self):
        self.results = pathlib.Path(rospy.get_param("~results_dir"))
        shutil.rmtree(self.results, ignore_errors=True)   # a previous run's files prove nothing
        self.statuses, self.skins = [], []
        rospy.Subscriber("/guide/status", GuideStatus, self.statuses.append, queue_size=100)
        rospy.Subscriber("/guide/skin_estimate", PointCloud2, lambda m: self.skins.append(cloud_to_points(m)),
                         queue_size=10)

    def test_session_reaches_done_and_covers_the_reachable_voxels(self):
        wait_for_done(self, self.statuses)

        phantom_path = rospy.get_param("~phantom")
        package = pathlib.Path(rospkg.RosPack().get_path("freehand_us_guide"))
        config = runner.RunnerConfig(str(package / "config/simulation.yaml"), rospy.get_param("~guide_config"),
                                     str(package / "config/probe.yaml"), cache_dir="")
        roi, probe, poses = runner.truth_inputs(config, rospy.get_param("~voxel_size"))
        spec = yaml.safe_load(pathlib.Path(phantom_path).read_text())
        truth = metrics.ground_truth(spec, roi, probe.image, poses)
        snapshots = sorted((self.results / "maps").glob("map_after_path_*.npz"))
        self.assertTrue(snapshots, f"no voxel map snapshot in {self.results / 'maps'}")
        result = metrics.map_metrics(load_map(snapshots[-1]), truth)
        rospy.loginfo(f"curved session: {len(snapshots)} paths, coverage {result['coverage']:.3f}, of the "
                      f"reachable voxels {result['coverage_reachable']:.3f} ({truth.counts()})")
        self.assertGreaterEqual(result["coverage_reachable"], rospy.get_param("~min_coverage_reachable"))

        # The skin estimate: its fitted nodes within the workspace lie on the phantom's skin.
        self.assertTrue(self.skins and len(self.skins[-1]) > 100, "no skin estimate published")
        nodes = self.skins[-1]
        half = poses.workspace_size / 2.0
        inside = (np.abs(nodes[:, 0] - poses.workspace_center[0]) <= half) & (
            np.abs(nodes[:, 1] - poses.workspace_center[1]) <= half)
        error = nodes[inside, 2] - load_phantom(phantom_path).skin.height(nodes[inside, 0], nodes[inside, 1])
        rospy.loginfo(f"skin estimate: {inside.sum()} nodes in the workspace, height error median "
                      f"{1e3 * np.median(error):+.2f} mm, 95th percentile of |error| "
                      f"{1e3 * np.percentile(np.abs(error), 95):.2f} mm")
        self.assertGreater(inside.sum(), 100)
        self.assertLess(np.percentile(np.abs(error), 95), 3e-3)


if __name__ == "__main__":
    rospy.init_node("check_curved_session")
    rostest.rosrun("freehand_us_guide", "guide_curved", CurvedSessionTest)
