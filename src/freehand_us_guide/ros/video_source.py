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
from dataclasses import dataclass

import cv2
import numpy as np
import rospy
from sensor_msgs.msg import Image

from ..config import from_mapping
from ..geometry import ImageGeometry
from ..validation import check_range
from .conversions import array_to_image
from .params import read_config, read_probe_setup
from .sources import announce_geometry, fatal


@dataclass(frozen=True)
class VideoSourceConfig:
    """video_source's private parameters (config/video_source.yaml; guide.launch sets device)."""

    device: str = "0"                 # a V4L2 device number or path, or a video file
    crop: tuple[int, ...] = ()        # [x, y, width, height] pixels of the screen; (): the whole frame
    spacing_u: float = 0.0            # m per pixel of the crop along columns (0: probe.yaml's)
    spacing_v: float = 0.0            # m per pixel along rows (0: probe.yaml's)
    time_offset: float = 0.0          # s added to the capture time
    rate: float = 0.0                 # files: frames per second (0: the file's)
    loop: bool = False                # files: start again at the end
    open_timeout: float = 0.0         # s to keep trying to open the device (0: keep trying)

    def validate(self) -> None:
        if self.crop and (len(self.crop) != 4 or min(self.crop) < 0 or self.crop[2] < 8 or self.crop[3] < 8):
            raise ValueError(f"parameter 'crop' = {list(self.crop)!r} must be [] or [x, y, width, height] whole "
                             "pixels, width and height at least 8")
        check_range("spacing_u", self.spacing_u, 0.0, 0.01)
        check_range("spacing_v", self.spacing_v, 0.0, 0.01)
        check_range("time_offset", self.time_offset, -5.0, 5.0)
        check_range("rate", self.rate, 0.0, 1000.0)
        check_range("open_timeout", self.open_timeout, 0.0, 3600.0)


def video_source_config(params) -> VideoSourceConfig:
    """VideoSourceConfig from the node's private parameters (a plain mapping, testable without ROS).

    A whole number for ``device`` is a V4L2 device number (roslaunch reads ``video_device:=0`` as
    one); any other value that is not text is refused as in every other text parameter.
    """
    params = dict(params or {})
    device = params.get("device")
    if isinstance(device, int) and not isinstance(device, bool) and device >= 0:
        params["device"] = str(device)
    return from_mapping(VideoSourceConfig, params, "~")


class VideoSource:
    def __init__(self):
        config = read_config(video_source_config)
        self.device = config.device
        self.crop = config.crop
        self.setup = read_probe_setup()
        self.spacing_u = config.spacing_u or self.setup.image.spacing_u
        self.spacing_v = config.spacing_v or self.setup.image.spacing_v
        self.time_offset = rospy.Duration.from_sec(config.time_offset)
        self.rate = config.rate            # files: frames per second (0: the file's)
        self.loop = config.loop
        self.open_timeout = config.open_timeout   # 0: keep trying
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
                fatal(f"parameter 'device' = {self.device!r}: cannot open it as a V4L2 device or video file")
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
                fatal(f"parameter 'crop' = {list(self.crop)} reaches beyond the {columns}×{rows} frame")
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
