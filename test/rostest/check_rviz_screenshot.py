#!/usr/bin/python3
"""rostest driver: RViz shows the simulated session's voxels and probes in their colours.

Once RViz is up and has drawn a while, it waits for the next guided path and captures the RViz
window from the private X server a few seconds after that path arrives, while the simulated
operator still reads it (operator/reaction_lag in rviz_screenshot.test): the tracked probe is
still where the last path ended, not on the suggested one, which its mesh would hide. It keeps
the PNG with the test results and counts the display colours of ros/markers.py in the 3D view.

``--start-xvfb DISPLAY`` starts that private server instead (rviz_screenshot.test runs it while
roslaunch parses the file, before any node starts) and prints the server's pid.
"""
import os
import pathlib
import select
import subprocess
import sys
import tempfile
import time
import unittest

import numpy as np
import rosnode
import rospkg
import rospy
import rostest
from PIL import Image

from freehand_us_guide.msg import GuideStatus, ScanPath

SCREEN = "1600x1000x24"
# rviz/guide.rviz Background Color: the 3D view is the box of pixels in exactly this colour.
VIEW_BACKGROUND = (120, 126, 136)
# Hue ranges (degrees) with minimum saturation and value of the display colours in markers.py.
HUES = {
    "inclusion": ((350.0, 15.0), 0.6, 0.2),
    "suggested_probe": ((320.0, 350.0), 0.35, 0.3),
    "obstacle": ((38.0, 62.0), 0.6, 0.3),
    "tracked_probe": ((170.0, 200.0), 0.5, 0.2),
}


def start_xvfb(display: str, lifetime: float) -> int:
    """Start Xvfb on ``display`` and return its pid once it accepts clients; exit when it cannot.

    ``-terminate`` ends the server when its last client (RViz) goes; ``timeout`` ends it in any
    case after ``lifetime`` seconds, so a crashed test leaves no server behind.
    """
    ready_read, ready_write = os.pipe()
    log = open(pathlib.Path(tempfile.gettempdir()) / f"xvfb-{display.lstrip(':')}.log", "w")
    server = subprocess.Popen(
        ["timeout", str(int(lifetime)), "Xvfb", display, "-screen", "0", SCREEN, "-nolisten", "tcp",
         "-terminate", "-displayfd", str(ready_write)],
        pass_fds=(ready_write,), stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True)
    os.close(ready_write)
    readable, _, _ = select.select([ready_read], [], [], 30.0)
    number = os.read(ready_read, 32).decode().strip() if readable else ""
    if not number:
        server.kill()
        raise SystemExit(f"Xvfb did not start on {display} (display in use? see {log.name}); "
                         "pass display:=:<free number> to the test")
    return server.pid


def classify(rgb: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean mask per display colour of an (h, w, 3) uint8 image."""
    r, g, b = np.moveaxis(rgb.astype(float) / 255.0, -1, 0)
    val = np.maximum(np.maximum(r, g), b)
    spread = val - np.minimum(np.minimum(r, g), b)
    sat = np.where(val > 0.0, spread / np.maximum(val, 1e-9), 0.0)
    safe = np.maximum(spread, 1e-9)
    hue = np.select([val == r, val == g], [((g - b) / safe) % 6.0, (b - r) / safe + 2.0], (r - g) / safe + 4.0) * 60.0
    masks = {}
    for name, ((lo, hi), min_sat, min_val) in HUES.items():
        in_hue = (hue >= lo) & (hue < hi) if lo < hi else (hue >= lo) | (hue < hi)
        masks[name] = in_hue & (sat >= min_sat) & (val >= min_val)
    return masks


def view_box(rgb: np.ndarray) -> tuple[slice, slice]:
    """Rows and columns of the 3D view: the bounding box of its background colour."""
    background = np.all(np.abs(rgb.astype(int) - VIEW_BACKGROUND) <= 2, axis=-1)
    rows, columns = np.flatnonzero(background.any(axis=1)), np.flatnonzero(background.any(axis=0))
    if len(rows) == 0:
        raise AssertionError(f"no pixel in the 3D view's background colour {VIEW_BACKGROUND}")
    return slice(rows[0], rows[-1] + 1), slice(columns[0], columns[-1] + 1)


def results_dir() -> pathlib.Path:
    """Where rostest writes this test's XML (from --gtest_output), else $ROS_HOME/test_results."""
    for arg in sys.argv:
        if arg.startswith("--gtest_output=xml:"):
            return pathlib.Path(arg.split(":", 1)[1]).parent
    return pathlib.Path(rospkg.get_test_results_dir()) / "freehand_us_guide"


class RvizScreenshotTest(unittest.TestCase):
    def setUp(self):
        self.statuses, self.arrivals = [], {}
        rospy.Subscriber("/guide/status", GuideStatus, self.statuses.append, queue_size=20)
        rospy.Subscriber("/guide/scan_path", ScanPath, self._on_path, queue_size=10)

    def _on_path(self, path: ScanPath) -> None:
        self.arrivals.setdefault(path.id, (time.monotonic(), path))

    def wait_for(self, condition, what: str, deadline: float) -> None:
        while not rospy.is_shutdown() and time.monotonic() < deadline:
            if condition():
                return
            rospy.sleep(0.5)
        self.fail(f"timed out waiting for {what}")

    def guided_after(self, since: float) -> tuple[float, ScanPath] | None:
        """The first guided path that arrived after ``since`` (monotonic s), once the map holds
        inclusion and obstacle voxels."""
        status = self.statuses[-1] if self.statuses else None
        least = rospy.get_param("~min_voxels")
        if status is None or status.voxels_inclusion < least or status.voxels_obstacle < least:
            return None
        guided = [(t, p) for t, p in self.arrivals.values()
                  if t > since and p.kind in (ScanPath.LINEAR, ScanPath.FAN, ScanPath.REFINE)]
        return min(guided, key=lambda item: item[0]) if guided else None

    def capture(self, display: str) -> np.ndarray:
        """The RViz top-level window as RGB, saved as rviz_screenshot.png with the test results."""
        tree = subprocess.run(["xwininfo", "-display", display, "-root", "-tree"], capture_output=True, text=True,
                              check=True).stdout
        windows = [line.split()[0] for line in tree.splitlines() if "RViz" in line and line.strip().startswith("0x")]
        self.assertTrue(windows, f"no RViz window on {display}:\n{tree}")
        path = results_dir() / "rviz_screenshot.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["import", "-display", display, "-window", windows[0], f"png:{path}"], check=True)
        rospy.loginfo(f"screenshot: {path}")
        return np.asarray(Image.open(path).convert("RGB"))

    def test_display_shows_classes_and_probes(self):
        display = rospy.get_param("~display")
        deadline = time.monotonic() + rospy.get_param("~timeout")
        # RViz connects to X before it registers with the master; only then may the test be an X
        # client (the server ends when its last client leaves).
        self.wait_for(lambda: "/rviz" in rosnode.get_node_names(), "the rviz node", deadline)
        rospy.sleep(rospy.get_param("~settle"))   # a few marker updates and frames (software GL is slow)
        since = time.monotonic()
        self.wait_for(lambda: self.guided_after(since) is not None,
                      "a guided path after RViz came up, with inclusion + obstacle voxels", deadline)
        arrival, path = self.guided_after(since)
        rospy.sleep(max(0.0, arrival + rospy.get_param("~capture_delay") - time.monotonic()))
        late = time.monotonic() - arrival
        lag = rospy.get_param("operator_node/operator/reaction_lag")
        self.assertLess(late, lag, f"the capture came {late:.1f} s after path {path.id} arrived: the operator "
                                   f"(reaction_lag {lag} s) may have moved onto it")
        rgb = self.capture(display)
        rospy.loginfo(f"captured {late:.1f} s after path {path.id} ({path.description}) arrived")
        rows, columns = view_box(rgb)
        view = rgb[rows, columns]
        self.assertGreater(view.shape[0] * view.shape[1], 0.3 * rgb.shape[0] * rgb.shape[1],
                           f"3D view {view.shape[1]}×{view.shape[0]} is a small part of the window")
        fractions = {name: float(mask.mean()) for name, mask in classify(view).items()}
        rospy.loginfo("3D view colour fractions: " + ", ".join(f"{k} {v:.4f}" for k, v in fractions.items()))
        bounds = rospy.get_param("~fractions")
        for name, (low, high) in bounds.items():
            self.assertTrue(low <= fractions[name] <= high,
                            f"{name} covers {fractions[name]:.4f} of the 3D view, expected [{low}, {high}]")


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--start-xvfb":
        print(start_xvfb(sys.argv[2], float(sys.argv[3]) if len(sys.argv) > 3 else 900.0))
        sys.exit(0)
    rospy.init_node("check_rviz_screenshot")
    rostest.rosrun("freehand_us_guide", "rviz_screenshot", RvizScreenshotTest)
