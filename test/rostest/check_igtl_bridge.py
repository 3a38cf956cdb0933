#!/usr/bin/python3
"""rostest driver: PLUS's spine recording streamed by a real OpenIGTLink server (pyigtl's) →
igtl_bridge → calculation_node, and the same recording through replay → calculation_node.

Every frame sent is registered; the bridge's map equals the map made offline by the core
(ImageAnalyzer + Registrar, no ROS) within 0.1 % of its voxels; replay's map equals the
bridge's within 0.1 %; every known voxel lies within one voxel of the region PLUS's own
NN/MEAN reference reconstruction fills.
"""
import pathlib
import shutil
import time
import unittest

import numpy as np
import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray

from freehand_us_guide.io.map_io import load_map
from freehand_us_guide.io.plus import frame_transforms, read_plus_config, read_plus_sequence
from freehand_us_guide.io.tracked_frames import sweep_roi
from freehand_us_guide.msg import GuideStatus, ScanPath
from freehand_us_guide.ros.conversions import pose_to_matrix
from freehand_us_guide.ros.venv import import_from_venv
from freehand_us_guide.srv import ConfirmPath

import spine_common

NAMESPACES = ("igtl", "replay")


class IgtlBridgeTest(unittest.TestCase):
    def setUp(self):
        self.maps = {ns: pathlib.Path(rospy.get_param(f"~map_dir_{ns}")) for ns in NAMESPACES}
        for folder in self.maps.values():
            shutil.rmtree(folder, ignore_errors=True)       # a previous run's maps prove nothing
        self.status = {}
        self.diagnostics = {}
        for ns in NAMESPACES:
            rospy.Subscriber(f"/{ns}/guide/status", GuideStatus, self._on_status, callback_args=ns, queue_size=10)
        rospy.Subscriber("/diagnostics", DiagnosticArray, self._on_diagnostics, queue_size=10)
        self.paths = {}
        rospy.Subscriber("/igtl/guide/scan_path", ScanPath, lambda m: self.paths.__setitem__(m.id, m), queue_size=10)

    def _on_status(self, status, ns):
        self.status[ns] = status

    def _on_diagnostics(self, array):
        for status in array.status:
            if status.name.startswith("igtl_bridge"):
                self.diagnostics = {v.key: v.value for v in status.values}

    def stream(self, port):
        """A pyigtl server sends each frame's ProbeToReference TRANSFORM and its IMAGE (matrix:
        ImageToProbe, mm) at the recorded timing, stamped with the send time."""
        pyigtl = import_from_venv("pyigtl")
        sequence = read_plus_sequence(spine_common.SEQUENCE)
        config = read_plus_config(spine_common.CONFIG)
        probe_to_reference, valid = frame_transforms(sequence, config, source="Probe", target="Reference")
        image_to_probe = config.coordinate_definitions[("Image", "Probe")]
        mm = np.diag([1e3, 1e3, 1e3, 1.0])
        server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
        deadline = time.monotonic() + 60.0
        while not server.is_connected() and time.monotonic() < deadline:
            time.sleep(0.05)
        self.assertTrue(server.is_connected(), "igtl_bridge did not connect to the test's OpenIGTLink server")
        time.sleep(0.5)
        start, first = time.monotonic(), sequence.timestamps[0]
        sent = 0
        for index in range(len(sequence.images)):
            if not valid[index]:
                continue
            delay = start + sequence.timestamps[index] - first - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            stamp = time.time()
            pose = mm @ probe_to_reference[index] @ np.linalg.inv(mm)
            server.send_message(pyigtl.TransformMessage(pose, timestamp=stamp, device_name="ProbeToReference"))
            server.send_message(pyigtl.ImageMessage(sequence.images[index][None],
                                                    ijk_to_world_matrix=mm @ image_to_probe,
                                                    world_coordinate_system="ras", timestamp=stamp,
                                                    device_name="Image"))
            sent += 1
        return server, sent

    def test_spine_over_openigtlink_and_replay(self):
        server, sent = self.stream(rospy.get_param("~port"))
        frames = spine_common.spine_frames()
        self.assertEqual(sent, int(frames.valid.sum()))
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and not all(
                ns in self.status and self.status[ns].images_registered >= sent for ns in NAMESPACES):
            time.sleep(0.2)
        for ns in NAMESPACES:
            self.assertIn(ns, self.status, f"no /{ns}/guide/status")
            status = self.status[ns]
            drops = dict(zip(status.drop_reasons, status.drop_counts))
            print(f"[{ns}] registered {status.images_registered} of {sent} frames; drops {drops}")
            self.assertEqual(status.images_registered, sent, f"{ns}: frames lost; drops {drops}")
            self.assertEqual(sum(drops.values()), 0, f"{ns}: drops {drops}")
        maps = {}
        for ns in NAMESPACES:
            response = rospy.ServiceProxy(f"/{ns}/guide/confirm_path", ConfirmPath)(path_id=0)
            self.assertTrue(response.success, f"{ns}: {response.message}")
        for ns in NAMESPACES:
            path = self.maps[ns] / "map_after_path_000.npz"
            deadline = time.monotonic() + 30.0
            while not path.exists() and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(0.5)
            maps[ns] = load_map(path)
        known = int((maps["igtl"].state > 0).sum())
        labelmap, deadline = None, time.monotonic() + 20.0
        while time.monotonic() < deadline:      # the first labelmaps were sent while frames came in
            message = server.wait_for_message("GuideMap", timeout=1.0)
            if message is not None:
                labelmap = message
                if int((np.asarray(message.image) > 0).sum()) == known:
                    break
        target = None
        while True:                               # the latest suggested pose the bridge sent back
            message = server.wait_for_message("TargetToReference", timeout=2.0)
            if message is None:
                break
            target = message
        action = server.wait_for_message("GuideNextAction", timeout=2.0)
        server.stop()

        # The region of interest is the sweep's box, as the core computes it.
        expected = sweep_roi(frames.poses[frames.valid], frames.geometry, maps["igtl"].voxel_size, 0.01)
        for ns in NAMESPACES:
            np.testing.assert_allclose(maps[ns].config.center, expected.center, atol=1e-5)
            np.testing.assert_allclose(maps[ns].config.size, expected.size, atol=1e-9)
        offline = spine_common.offline_map(frames, maps["igtl"].config)
        known_offline = int((offline.state != 0).sum())
        igtl_vs_offline = spine_common.differing_fraction(maps["igtl"], offline)
        replay_vs_igtl = spine_common.differing_fraction(maps["replay"], maps["igtl"])
        replay_vs_offline = spine_common.differing_fraction(maps["replay"], offline)
        known, outside = spine_common.known_outside_plus_region(maps["igtl"])
        print(f"map {maps['igtl'].shape} voxels of {maps['igtl'].voxel_size * 1e3:.1f} mm; known: igtl {known}, "
              f"offline {known_offline}; differing voxels: igtl vs offline {100 * igtl_vs_offline:.4f} %, "
              f"replay vs igtl {100 * replay_vs_igtl:.4f} %, replay vs offline {100 * replay_vs_offline:.4f} %; "
              f"known voxels beyond one voxel of PLUS's reference region: {outside}")
        print(f"bridge diagnostics: {self.diagnostics}")
        # The labelmap sent back over OpenIGTLink holds the map's known voxels, at their places (mm).
        self.assertIsNotNone(labelmap, "no GuideMap IMAGE from igtl_bridge")
        voxel_map = maps["igtl"]
        flat = np.flatnonzero(voxel_map.state.reshape(-1))
        expected_labels = voxel_map.state.reshape(-1)[flat].astype(int)
        expected_labels[voxel_map.weak.reshape(-1)[flat]] = 5
        expected_labels[voxel_map.blurred.reshape(-1)[flat]] = 4
        centres_mm = np.c_[voxel_map.centers_of(flat) * 1e3, np.ones(len(flat))]
        ijk = np.rint((np.linalg.inv(labelmap.ijk_to_world_matrix) @ centres_mm.T)[:3].T).astype(int)
        image = np.asarray(labelmap.image)
        print(f"GuideMap labelmap {image.shape} (k, j, i), {int((image > 0).sum())} labelled voxels, map known "
              f"{len(flat)}")
        self.assertEqual(int((image > 0).sum()), len(flat))
        # The suggested probe pose went back as a TRANSFORM in mm (map = Reference here).
        self.assertIsNotNone(target, "no TargetToReference TRANSFORM")
        latest = self.paths[max(self.paths)]
        expected_target = pose_to_matrix(latest.poses[0])
        expected_target[:3, 3] *= 1e3
        print(f"TargetToReference = path {latest.id} first pose, translation "
              f"{np.round(np.asarray(target.matrix)[:3, 3], 2).tolist()} mm; GuideNextAction "
              f"{getattr(action, 'string', None)!r}")
        np.testing.assert_allclose(np.asarray(target.matrix), expected_target, atol=1e-3)
        np.testing.assert_array_equal(image[ijk[:, 2], ijk[:, 1], ijk[:, 0]], expected_labels)
        self.assertGreater(known_offline, 1000, "the offline map is nearly empty: the comparison would prove nothing")
        self.assertLessEqual(igtl_vs_offline, 0.001)
        self.assertLessEqual(replay_vs_igtl, 0.001)
        self.assertEqual(outside, 0)
        self.assertEqual(self.diagnostics.get("images_published"), str(sent))
        self.assertEqual(self.diagnostics.get("poses_published"), str(sent))
        for key, value in self.diagnostics.items():
            if key.startswith("dropped_") and key != "dropped_ignored_device":
                self.assertEqual(value, "0", key)


if __name__ == "__main__":
    rospy.init_node("check_igtl_bridge")
    rostest.rosrun("freehand_us_guide", "igtl_bridge", IgtlBridgeTest)
