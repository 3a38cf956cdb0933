#!/usr/bin/python3
"""rostest driver: a simulated session survives kill -9 of calculation_node (it respawns, goes on
with the same path ids, registers what it missed from the recording) and a session is resumed
from its folder by a new launch (resume:=<folder>).

The driver launches guide.launch itself (roslaunch's API, on the test's master), so it can
start the second launch after the first.
"""
import bisect
import pathlib
import json
import os
import shutil
import signal
import tempfile
import threading
import time
import unittest
import xmlrpc.client

import rosgraph
import roslaunch
import rospkg
import rospy
import rostest
from sensor_msgs.msg import Image

from freehand_us_guide.msg import GuideStatus, ScanPath

VOXEL = "0.005"


def node_pid(name: str) -> int:
    master = rosgraph.Master("/check_durability")
    return xmlrpc.client.ServerProxy(master.lookupNode(name)).getPid("/check_durability")[2]


def drops(status: GuideStatus) -> dict:
    """Dropped images by reason: a refused confirm (stale_confirm) is a service call, not an image
    (the operator retries a confirm the dead node missed; the respawned node may have completed
    the path by tracking meanwhile)."""
    return {reason: count for reason, count in zip(status.drop_reasons, status.drop_counts)
            if reason != GuideStatus.STALE_CONFIRM}


class DurabilityTest(unittest.TestCase):
    def setUp(self):
        self.lock = threading.Lock()
        self.statuses: list[GuideStatus] = []
        self.paths: list[tuple[float, int]] = []          # (arrival, id) of every guide/scan_path message
        self.stamps: list[float] = []                     # every image's stamp, as the simulator sent it
        rospy.Subscriber("/guide/status", GuideStatus, self._on_status, queue_size=100)
        rospy.Subscriber("/guide/scan_path", ScanPath, self._on_path, queue_size=100)
        rospy.Subscriber("/us/image", Image, self._on_image, queue_size=500, buff_size=2 ** 26)
        self.folder = pathlib.Path(tempfile.mkdtemp(prefix="freehand_us_guide_durability_"))
        self.launch_file = os.path.join(rospkg.RosPack().get_path("freehand_us_guide"), "launch", "guide.launch")
        self.launches = []

    def tearDown(self):
        for launch in self.launches:
            launch.shutdown()
        shutil.rmtree(self.folder, ignore_errors=True)

    def _on_status(self, status):
        with self.lock:
            self.statuses.append(status)

    def _on_path(self, path):
        with self.lock:
            self.paths.append((time.monotonic(), path.id))

    def _on_image(self, image):
        with self.lock:
            self.stamps.append(image.header.stamp.to_sec())

    def launch(self, *args):
        parent = roslaunch.parent.ROSLaunchParent(
            roslaunch.rlutil.get_or_generate_uuid(None, False),
            [(self.launch_file, ["rviz:=false", f"voxel_size:={VOXEL}", f"sessions:={self.folder / 'sessions'}",
                                 *args])], is_core=False)
        parent.start()
        self.launches.append(parent)
        return parent

    def wait_for(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                status = self.statuses[-1] if self.statuses else None
            if status is not None and predicate(status):
                return status
            time.sleep(0.05)
        with self.lock:
            last = self.statuses[-1] if self.statuses else None
        self.fail(f"timed out after {timeout} s waiting for {what}; last status: "
                  f"{None if last is None else (last.phase, last.paths_completed, last.images_registered)}")

    def images_between(self, start: float, end: float) -> int:
        with self.lock:
            stamps = sorted(self.stamps)
        return bisect.bisect_right(stamps, end) - bisect.bisect_right(stamps, start)

    def test_kill_respawn_resume(self):
        results = self.folder / "results"
        self.launch(f"results_dir:={results}")
        before = self.wait_for(lambda s: s.paths_completed >= 2 and s.current_path_id >= 2, 240.0,
                               "two completed paths")
        session_dir = pathlib.Path(before.session_dir)
        # A copy of the folder now is an unfinished session for the resume:=<folder> launch below.
        # Copied before the kill, not after the recovery: at 5 mm the session may end within the
        # recovery (seen once: path 2, the last, suggested 14:59:48.8, node back 14:59:52.2, DONE
        # 14:59:57.0; the copy, made after registration resumed, held a DONE session).
        unfinished = self.folder / "unfinished"
        for attempt in range(3):            # rosbag may close (rename) its .bag.active part mid-copy
            try:
                shutil.copytree(session_dir, unfinished, ignore=shutil.ignore_patterns(".*.tmp"))
                break
            except shutil.Error as error:
                rospy.logwarn(f"copy {attempt + 1} of the live session folder raced rosbag: {error}")
                shutil.rmtree(unfinished, ignore_errors=True)
        else:
            self.fail("the live session folder could not be copied in 3 attempts")
        copied = self.wait_for(lambda s: True, 5.0, "a status")
        self.assertIn(copied.phase, ("INITIAL", "GUIDING"), "the session ended before its folder was copied")

        os.kill(node_pid("/calculation_node"), signal.SIGKILL)
        killed = time.monotonic()
        with self.lock:
            killed_stamp = self.stamps[-1]
        resumed = self.wait_for(lambda s: s.resumed_from != "", 60.0, "the respawned node's status")
        with self.lock:
            resumed_stamp = self.stamps[-1]
            republished = [path_id for arrival, path_id in self.paths if arrival > killed]
        down = self.images_between(killed_stamp, resumed_stamp)
        rospy.loginfo(f"calculation_node down for {resumed_stamp - killed_stamp:.1f} s: {down} images published")
        self.assertGreaterEqual(down, 20, "the node was not down long enough to test recovery")
        self.assertEqual(resumed.session_dir, before.session_dir)
        self.assertGreaterEqual(resumed.paths_suggested, before.paths_suggested)
        self.assertTrue(republished, "the respawned node did not publish its path")
        self.assertIn(republished[0], (before.current_path_id, before.current_path_id + 1),
                      "the respawned node did not go on with the path it had suggested")

        # Every image from the last status before the kill on is registered or counted as dropped.
        later = self.wait_for(lambda s: s.last_image_stamp.to_sec() > resumed_stamp + 2.0, 60.0,
                              "registration after the restart")
        sent = self.images_between(before.last_image_stamp.to_sec(), later.last_image_stamp.to_sec())
        counted = (later.images_registered + sum(drops(later).values())
                   - before.images_registered - sum(drops(before).values()))
        dropped = {k: v - drops(before)[k] for k, v in drops(later).items() if v != drops(before)[k]}
        rospy.loginfo(f"images from {before.last_image_stamp.to_sec():.3f} to {later.last_image_stamp.to_sec():.3f}: "
                      f"{sent} sent, {counted} registered or dropped ({dropped})")
        self.assertEqual(counted, sent)
        self.assertEqual(set(dropped) - {"no_contact"}, set(), f"images lost: {dropped}")
        self.assertGreaterEqual(later.images_registered - before.images_registered, sent - dropped.get("no_contact", 0))

        done = self.wait_for(lambda s: s.phase == "DONE", 300.0, "DONE after the restart")
        summary = json.loads((results / "summary.json").read_text())
        ids = [record["id"] for record in summary["paths"]]
        self.assertEqual(ids, list(range(len(ids))), "path ids do not continue across the restart")
        self.assertEqual(len(ids), done.paths_suggested)
        self.assertGreater(len(ids), before.paths_completed)

        # A new launch resumes the copied session from its folder.
        for launch in self.launches:
            launch.shutdown()
        self.launches.clear()
        with self.lock:
            self.statuses.clear()
            self.paths.clear()
        self.launch(f"resume:={unfinished}")
        again = self.wait_for(lambda s: s.resumed_from != "", 60.0, "the resumed launch's status")
        self.assertEqual(again.session_dir, str(unfinished))
        self.assertIn(again.phase, ("INITIAL", "GUIDING"))
        self.assertGreaterEqual(again.paths_suggested, copied.paths_suggested - 1)
        self.assertLessEqual(again.paths_suggested, copied.paths_suggested)
        with self.lock:
            first = self.paths[0][1] if self.paths else None
        self.assertEqual(first, again.current_path_id)
        self.wait_for(lambda s: s.paths_completed > again.paths_completed, 120.0,
                      "the resumed session completing its path")


if __name__ == "__main__":
    rospy.init_node("check_durability")
    rostest.rosrun("freehand_us_guide", "durability", DurabilityTest)
