"""simulation_node: renders the phantom's B-mode image at the probe's true pose and publishes it.

The true pose comes from tf (``sim_probe``, published by operator_node); the image is stamped
with that pose's time, so the calculation node looks the tracked pose up at the same instant.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import rospy
import tf2_ros
from sensor_msgs.msg import Image

from ..config import from_mapping
from ..simulation.bmode import BModeSimulator, RendererConfig
from ..simulation.operator import OperatorConfig
from ..simulation.phantom import load_phantom
from ..validation import check_range
from .conversions import array_to_image, transform_to_matrix
from .params import read_config, read_probe_setup
from .timer_publish import publish_unless_shutdown


@dataclass(frozen=True)
class SimulationParameters:
    """Private parameters of simulation_node and operator_node. Both load config/simulation.yaml,
    so each takes, and checks, the other's keys too: a typo is refused by both."""

    publish_rate: float = 20.0                 # Hz, simulation_node's image stream
    phantom: str = ""                          # phantom YAML (simulation_node needs one)
    renderer: RendererConfig = field(default_factory=RendererConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    tf_rate: float = 50.0                      # Hz, operator_node's tf
    confirm_delay: float = 3.0                 # s a finished path waits before operator_node confirms it
    true_frame: str = "sim_probe"              # tf frame of where the probe really is
    start_position: tuple[float, float, float] = (0.0, 0.0, -0.10)   # m, the operator's probe at start
    seed: int = 0                              # operator noise

    def validate(self) -> None:
        check_range("publish_rate", self.publish_rate, 0.1, 200.0)
        check_range("tf_rate", self.tf_rate, 1.0, 1000.0)
        check_range("confirm_delay", self.confirm_delay, 0.0, 600.0)
        if not self.true_frame:
            raise ValueError("parameter 'true_frame' = '': a tf frame name")


def simulation_parameters(params: dict) -> SimulationParameters:
    """SimulationParameters from a node's private parameters (a plain mapping, testable without ROS)."""
    return from_mapping(SimulationParameters, params, "~")


MAX_FUTURE = 0.5   # s a pose may be stamped ahead of the clock (calculation_node's node/max_future)


class SimulationNode:
    def __init__(self):
        self.probe = read_probe_setup()
        config = read_config(simulation_parameters)
        self.rate = config.publish_rate
        self.true_frame = config.true_frame
        try:
            phantom = load_phantom(config.phantom)
        except OSError as error:
            rospy.logfatal(f"{rospy.get_name()}: parameter 'phantom' = {config.phantom!r}: "
                           f"a readable phantom YAML file ({error.strerror or error})")
            raise SystemExit(2) from error
        except ValueError as error:                # names the file and its key
            rospy.logfatal(f"{rospy.get_name()}: {error}")
            raise SystemExit(2) from error
        rospy.loginfo("simulation_node: preparing the phantom volumes ...")
        self.simulator = BModeSimulator(phantom, self.probe.image, config.renderer)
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
        ahead = (stamp - rospy.Time.now()).to_sec()
        if ahead > MAX_FUTURE:
            # tf2 keeps it as the newest pose and refuses every real one more than its cache older:
            # forget it (static transforms stay), the tracker's next pose starts the frame's history again.
            rospy.logwarn_throttle(2.0, f"simulation_node: dropped a pose of {self.true_frame} stamped {ahead:.1f} s "
                                        "ahead of the clock")
            self.tf.clear()
            return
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
