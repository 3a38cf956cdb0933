"""video_source: B-mode images from a frame grabber (V4L2 device) or a video file (OpenCV
VideoCapture), cropped to the image region of the scanner's screen.

``~device``: a V4L2 device number (``0``) or path (``/dev/video0``), or a video file.
``~crop``: [x, y, width, height] pixels of the screen that hold the B-mode image (the rest is
on-screen text and menus; [] keeps the whole frame). ``~spacing_u``/``~spacing_v``: m per
pixel of the crop (0: config/probe.yaml's); measure them on the screen's depth scale
(docs/hardware.md). Each frame is stamped at its capture plus ``~time_offset`` (a grabber's
latency is negative) and published mono8 on ``us/image``. The pose comes from the tracker on
tf. A device that is not there yet is opened again every second; a frame that cannot be read
is counted; a file ends (or loops with ``~loop``).
"""
from __future__ import annotations

import time

import cv2
import numpy as np
import rospy
from sensor_msgs.msg import Image

from ..geometry import ImageGeometry
from .conversions import array_to_image
from .params import read_probe_setup
from .sources import announce_geometry, fatal, param


class VideoSource:
    def __init__(self):
        self.device = str(rospy.get_param("~device", "0"))
        crop = rospy.get_param("~crop", [])
        if crop and (len(crop) != 4 or any(not isinstance(v, int) or v < 0 for v in crop) or crop[2] < 8
                     or crop[3] < 8):
            fatal(f"parameter '~crop' = {crop!r} must be [] or [x, y, width, height] whole pixels, width and "
                  "height at least 8")
        self.crop = tuple(crop)
        self.setup = read_probe_setup()
        self.spacing_u = param("spacing_u", 0.0, 0.0, 0.01) or self.setup.image.spacing_u
        self.spacing_v = param("spacing_v", 0.0, 0.0, 0.01) or self.setup.image.spacing_v
        self.time_offset = rospy.Duration.from_sec(param("time_offset", 0.0, -5.0, 5.0))
        self.rate = param("rate", 0.0, 0.0, 1000.0)      # files: frames per second (0: the file's)
        self.loop = param("loop", False)
        self.open_timeout = param("open_timeout", 0.0, 0.0, 3600.0)   # 0: keep trying
        self.image_pub = rospy.Publisher("us/image", Image, queue_size=30)
        self.published = self.failed_reads = 0
        self.geometry = None

    def _open(self):
        source = int(self.device) if self.device.isdigit() else self.device
        started = time.monotonic()
        while not rospy.is_shutdown():
            capture = cv2.VideoCapture(source)
            if capture.isOpened():
                return capture
            if self.open_timeout and time.monotonic() - started > self.open_timeout:
                fatal(f"parameter '~device' = {self.device!r}: cannot open it as a V4L2 device or video file")
            rospy.logwarn_throttle(5.0, f"video_source: cannot open '{self.device}' yet; trying again")
            time.sleep(1.0)
        return None

    def _frame_to_image(self, frame: np.ndarray) -> np.ndarray:
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        if grey.dtype != np.uint8:
            grey = cv2.convertScaleAbs(grey, alpha=255.0 / max(1.0, float(np.iinfo(grey.dtype).max)))
        if self.crop:
            x, y, width, height = self.crop
            rows, columns = grey.shape
            if x + width > columns or y + height > rows:
                fatal(f"parameter '~crop' = {list(self.crop)} reaches beyond the {columns}×{rows} frame")
            grey = grey[y:y + height, x:x + width]
        return np.ascontiguousarray(grey)

    def run(self) -> None:
        capture = self._open()
        if capture is None:
            return
        is_file = not self.device.isdigit() and not self.device.startswith("/dev/")
        fps = self.rate or (capture.get(cv2.CAP_PROP_FPS) if is_file else 0.0) or 30.0
        rospy.loginfo(f"video_source: '{self.device}' opened ({'file at %.1f fps' % fps if is_file else 'device'}), "
                      f"crop {list(self.crop) or 'none'}")
        next_due = time.monotonic()
        while not rospy.is_shutdown():
            if is_file:
                delay = next_due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                next_due += 1.0 / fps
            ok, frame = capture.read()
            stamp = rospy.Time.now() + self.time_offset
            if not ok:
                if is_file:
                    if self.loop:
                        capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
                        continue
                    rospy.loginfo(f"video_source: end of '{self.device}' after {self.published} frames")
                    break
                self.failed_reads += 1
                rospy.logwarn_throttle(5.0, f"video_source: {self.failed_reads} frames could not be read")
                time.sleep(0.01)
                continue
            image = self._frame_to_image(frame)
            geometry = ImageGeometry(rows=image.shape[0], columns=image.shape[1], spacing_u=self.spacing_u,
                                     spacing_v=self.spacing_v, kind=self.setup.image.kind,
                                     radius=self.setup.image.radius, fan_angle=self.setup.image.fan_angle)
            if geometry != self.geometry:
                announce_geometry(geometry)
                self.geometry = geometry
            self.image_pub.publish(array_to_image(image, self.setup.frames.image, stamp))
            self.published += 1
        capture.release()
        rospy.spin()


def main() -> None:
    rospy.init_node("video_source")
    VideoSource().run()
