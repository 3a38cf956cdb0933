"""simulation_node: renders the phantom's B-mode image at the probe's true pose and publishes it.

The true pose comes from tf (``sim_probe``, published by operator_node); the image is stamped
with that pose's time, so the calculation node looks the tracked pose up at the same instant.
"""
from __future__ import annotations

import rospy
import tf2_ros
from sensor_msgs.msg import Image

from ..config import from_mapping
from ..simulation.bmode import BModeSimulator, RendererConfig
from ..simulation.phantom import load_phantom
from ..validation import check_range
from .conversions import array_to_image, transform_to_matrix
from .params import read_config, read_probe_setup
from .timer_publish import publish_unless_shutdown


class SimulationNode:
    def __init__(self):
        self.probe = read_probe_setup()
        params = rospy.get_param("~", {})
        self.rate = float(params.get("publish_rate", 20.0))
        self.true_frame = params.get("true_frame", "sim_probe")
        try:
            check_range("~publish_rate", self.rate, 0.1, 200.0)
            phantom = load_phantom(params["phantom"])
        except (KeyError, OSError, ValueError) as error:
            rospy.logfatal(f"simulation_node: parameter '~phantom' (a phantom YAML file) or '~publish_rate': {error}")
            raise SystemExit(2) from error
        renderer = read_config(lambda p: from_mapping(RendererConfig, p.get("renderer"), "~renderer"))
        rospy.loginfo("simulation_node: preparing the phantom volumes ...")
        self.simulator = BModeSimulator(phantom, self.probe.image, renderer)
        self.tf = tf2_ros.Buffer()
        self.listener = tf2_ros.TransformListener(self.tf)
        self.publisher = rospy.Publisher("us/image", Image, queue_size=10)
        self.last_stamp = rospy.Time(0)
        self.frames = 0

    def _tick(self, _event) -> None:
        try:
            transform = self.tf.lookup_transform(self.probe.frames.map, self.true_frame, rospy.Time(0))
        except tf2_ros.TransformException:
            rospy.logwarn_throttle(5.0, f"simulation_node: waiting for {self.probe.frames.map} → {self.true_frame}")
            return
        stamp = transform.header.stamp
        if stamp <= self.last_stamp:
            return                      # no new pose since the last frame
        self.last_stamp = stamp
        try:
            image = self.simulator.render(transform_to_matrix(transform.transform))
        except ValueError as error:     # a NaN or absurd pose: skip the frame, keep the timer alive
            rospy.logwarn_throttle(2.0, f"simulation_node: no image for pose at {stamp.to_sec():.3f}: {error}")
            return
        if not publish_unless_shutdown(self.publisher.publish, array_to_image(image, self.probe.frames.image, stamp)):
            return
        self.frames += 1

    def run(self) -> None:
        rospy.Timer(rospy.Duration(1.0 / self.rate), self._tick)
        rospy.loginfo(f"simulation_node: publishing {self.probe.image.rows}×{self.probe.image.columns} images "
                      f"at {self.rate:.0f} Hz")
        rospy.spin()


def main() -> None:
    rospy.init_node("simulation_node")
    SimulationNode().run()
