"""replay: a recording played into the live product at its recorded timing.

- a PLUS sequence (``.igs.mha``/``.mha``) with its device-set configuration (``~plus_config``,
  for the ImageToProbe calibration): each frame's image on ``us/image`` (mono8, frame
  ``us_image``) and its pose on tf as map → camera_link (ros/sources.py), the geometry in
  ``probe/image``;
- a rosbag: its image topic (``~bag_image_topic``), ``/tf`` and ``/tf_static`` as recorded.

``~clock`` true publishes ``/clock`` (for ``use_sim_time``) and stamps each frame with its
recorded time; false stamps frames with the wall time at which they are sent. ``~rate`` scales
the timing, ``~loop`` starts over (stamps keep increasing). ``~level`` (PLUS only) rotates the
recording's reference frame so that the mean probe handle axis points up (map z up).
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import rospy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from ..config import from_mapping
from ..io.tracked_frames import plus_tracked_frames
from ..validation import check_range
from .conversions import array_to_image
from .params import read_config, read_probe_setup
from .sources import PoseSink, ReferenceToMap, announce_geometry, fatal, level_rotation, wait_for_subscribers


@dataclass(frozen=True)
class ReplayConfig:
    """replay's private parameters (guide.launch sets file, plus_config, rate and loop)."""

    file: str = ""                              # a PLUS sequence (.igs.mha, .mha) or a rosbag (.bag); required
    plus_config: str = ""                       # PLUS device set with the ImageToProbe calibration
    rate: float = 1.0                           # timing factor
    loop: bool = False                          # start over at the end (stamps keep increasing)
    clock: bool = True                          # publish /clock and stamp with the recorded time
    level: bool = True                          # PLUS: turn the mean probe handle axis up
    start_delay: float = 0.5                    # s after the subscribers are there
    start_timeout: float = 30.0                 # s to wait for wait_for_node
    wait_for_node: str = "calculation_node"     # the node whose subscription starts the replay ("": anyone)
    file_timeout: float = 0.0                   # s to wait for the file to appear
    bag_image_topic: str = "/us/image"          # a rosbag's image topic
    reference_to_map: ReferenceToMap = field(default_factory=ReferenceToMap)

    def validate(self) -> None:
        if not self.file:
            raise ValueError("parameter 'file' is required: a PLUS sequence (.igs.mha, .mha) or a rosbag (.bag)")
        check_range("rate", self.rate, 0.01, 100.0)
        check_range("start_delay", self.start_delay, 0.0, 60.0)
        check_range("start_timeout", self.start_timeout, 0.0, 600.0)
        check_range("file_timeout", self.file_timeout, 0.0, 600.0)
        self.reference_to_map.check("reference_to_map")


def replay_config(params) -> ReplayConfig:
    """ReplayConfig from the node's private parameters (a plain mapping, testable without ROS)."""
    return from_mapping(ReplayConfig, params, "~")


class ClockPublisher:
    """/clock = first recorded time + elapsed wall time × rate, also after the recording ended
    (so that timeouts in the other nodes still run)."""

    def __init__(self, start: float, rate: float):
        self.publisher = rospy.Publisher("/clock", Clock, queue_size=10)
        self.start_wall, self.start, self.rate = time.monotonic(), start, rate
        self.stop = False
        self.lock = threading.Lock()
        self.publish(start)
        thread = threading.Thread(target=self._run, daemon=True)
        thread.start()

    def now(self) -> float:
        return self.start + (time.monotonic() - self.start_wall) * self.rate

    def publish(self, seconds: float) -> None:
        with self.lock:
            self.publisher.publish(Clock(clock=rospy.Time.from_sec(max(seconds, 0.0))))

    def _run(self) -> None:
        while not self.stop and not rospy.core.is_shutdown():
            self.publish(self.now())
            time.sleep(0.01)


class Replay:
    def __init__(self):
        self.config = config = read_config(replay_config)
        self.file = config.file
        self.rate = config.rate
        self.loop = config.loop
        self.clock = config.clock
        self.start_delay = config.start_delay
        self.start_timeout = config.start_timeout
        self.wait_for_node = config.wait_for_node
        deadline = time.monotonic() + config.file_timeout
        while not os.path.exists(self.file) and time.monotonic() < deadline and not rospy.is_shutdown():
            time.sleep(0.1)
        if not os.path.exists(self.file):
            fatal(f"parameter 'file' = {self.file!r}: no such file")
        self.published = 0
        self.skipped = 0
        self.image_pub = rospy.Publisher("us/image", Image, queue_size=100)

    # --- PLUS ----------------------------------------------------------------------------------
    def load_plus(self):
        setup = read_probe_setup()
        plus_config = self.config.plus_config
        try:
            frames = plus_tracked_frames(self.file, plus_config or None,
                                         spacing=(setup.image.spacing_u, setup.image.spacing_v))
        except (OSError, ValueError, KeyError) as error:
            fatal(f"cannot replay '{self.file}' (plus_config '{plus_config}'): {error}")
        if frames.skew > np.radians(5.0):
            rospy.logwarn(f"the calibration's columns and rows are {np.degrees(frames.skew):.1f}° off a right "
                          "angle; the product's image plane ignores the skew")
        valid = frames.valid
        if not valid.any():
            fatal(f"'{self.file}': no frame has a valid transform")
        reference_to_map = self.config.reference_to_map.matrix()
        if self.config.level:
            reference_to_map = level_rotation(frames.poses[valid]) @ reference_to_map
        rospy.loginfo(f"replay: {self.file}: {len(valid)} frames ({int(valid.sum())} tracked), "
                      f"{frames.stamps[-1] - frames.stamps[0]:.2f} s; reference → map "
                      f"{np.round(reference_to_map[:3], 4).tolist()}")
        announce_geometry(frames.geometry)
        self.sink = PoseSink(setup, reference_to_map)
        self.frames_setup = setup
        return frames

    def play_plus(self) -> None:
        frames = self.load_plus()
        stamps = frames.stamps - frames.stamps[0]
        period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 0.1
        self._wait_for_subscribers()
        first = max(float(frames.stamps[0]), 1.0)      # a zero stamp means "no time" in ROS
        clock = ClockPublisher(first - 0.5, self.rate) if self.clock else None
        start_wall = time.monotonic() + 0.5 / self.rate
        lap, offset = 0, 0.0
        image_frame = self.frames_setup.frames.image
        while not rospy.is_shutdown():
            for index in range(len(stamps)):
                if rospy.is_shutdown():
                    break
                if not frames.valid[index]:
                    self.skipped += 1
                    continue
                due = start_wall + (offset + stamps[index]) / self.rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                stamp = rospy.Time.from_sec(first + offset + stamps[index]) if self.clock else rospy.Time.now()
                if clock is not None:
                    clock.publish(stamp.to_sec())
                self.sink.publish(frames.poses[index], stamp)
                self.image_pub.publish(array_to_image(frames.images[index], image_frame, stamp))
                self.published += 1
            lap += 1
            rospy.loginfo(f"replay: lap {lap} done: {self.published} frames published, "
                          f"{self.skipped} without a valid pose skipped")
            if not self.loop:
                break
            offset += stamps[-1] + period
        rospy.spin()

    # --- rosbag --------------------------------------------------------------------------------
    def play_bag(self) -> None:
        import rosbag
        from tf2_msgs.msg import TFMessage
        image_topic = self.config.bag_image_topic
        tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=100)
        static_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=10, latch=True)
        try:
            bag = rosbag.Bag(self.file)
        except (rosbag.ROSBagException, OSError, ValueError) as error:
            fatal(f"'{self.file}' is not a readable rosbag: {error}")
        topics = [image_topic, "/tf", "/tf_static"]
        statics = []
        for _, message, _ in bag.read_messages(topics=["/tf_static"]):
            statics.extend(message.transforms)
        if statics:
            static_pub.publish(TFMessage(transforms=statics))
        begin = bag.get_start_time()
        self._wait_for_subscribers()
        clock = ClockPublisher(begin - 0.5, self.rate) if self.clock else None
        lap, offset = 0, 0.0
        duration = bag.get_end_time() - begin
        while not rospy.is_shutdown():
            start_wall = time.monotonic() + 0.5 / self.rate
            for topic, message, recorded in bag.read_messages(topics=topics):
                if rospy.is_shutdown() or topic == "/tf_static":
                    continue
                due = start_wall + (recorded.to_sec() - begin) / self.rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                shift = rospy.Duration.from_sec(offset)
                if clock is not None:
                    clock.publish(recorded.to_sec() + offset)
                if topic == "/tf":
                    for transform in message.transforms:
                        transform.header.stamp += shift
                    tf_pub.publish(message)
                else:
                    message.header.stamp += shift
                    self.image_pub.publish(message)
                    self.published += 1
            lap += 1
            rospy.loginfo(f"replay: lap {lap} of {self.file} done: {self.published} images published")
            if not self.loop:
                break
            offset += duration + 0.1
        rospy.spin()

    def _wait_for_subscribers(self) -> None:
        wait_for_subscribers(self.image_pub, self.wait_for_node, self.start_timeout, "playing")
        time.sleep(self.start_delay)

    def run(self) -> None:
        if self.file.endswith(".bag"):
            self.play_bag()
        else:
            self.play_plus()


def main() -> None:
    rospy.init_node("replay")
    Replay().run()
