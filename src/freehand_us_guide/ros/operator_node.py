"""operator_node: a simulated freehand operator and tracker.

It follows each suggested path, publishes map → camera_link as the tracker reports it (noise and
drift included) and map → sim_probe where the probe really is, for the simulator. When it has
finished a path and the calculation node has not moved on after ``confirm_delay`` seconds, it
confirms the path as an operator would press Enter.
"""
from __future__ import annotations

import threading

import rospy
import tf2_ros

from freehand_us_guide.msg import ScanPath as ScanPathMsg
from freehand_us_guide.srv import ConfirmPath

from ..geometry import invert_pose, upright_probe_pose
from ..simulation.operator import SimulatedOperator
from ..simulation.phantom import load_phantom
from .conversions import InvalidInput, matrix_to_transform, msg_to_scan_path
from .params import read_config, read_probe_setup
from .simulation_node import simulation_parameters
from .timer_publish import publish_unless_shutdown


class OperatorNode:
    def __init__(self):
        self.probe = read_probe_setup()
        config = read_config(simulation_parameters)
        self.rate = config.tf_rate
        self.confirm_delay = config.confirm_delay
        self.true_frame = config.true_frame
        # The hand keeps the probe on the phantom's skin, whatever height the path gives.
        try:
            skin = load_phantom(config.phantom).skin if config.phantom else None
        except (OSError, ValueError) as error:     # simulation_node says the same, naming the key
            rospy.logfatal(f"{rospy.get_name()}: parameter 'phantom' = {config.phantom!r}: {error}")
            raise SystemExit(2) from error
        self.operator = SimulatedOperator(config.operator, config.seed, upright_probe_pose(*config.start_position, 0.0),
                                          skin=skin)
        self.camera_from_probe = invert_pose(self.probe.camera_to_probe.matrix())
        self.broadcaster = tf2_ros.TransformBroadcaster()
        self.path_id: int | None = None
        self.finished_since: float | None = None
        self.confirmed: set[int] = set()
        self.confirm = rospy.ServiceProxy("guide/confirm_path", ConfirmPath)
        # The path callback and the timer run in different threads; the operator model is not
        # thread-safe (a new path swapped in mid-query once killed the timer thread).
        self.lock = threading.Lock()
        rospy.Subscriber("guide/scan_path", ScanPathMsg, self._on_path, queue_size=5)

    def _on_path(self, message: ScanPathMsg) -> None:
        if message.id == self.path_id or len(message.poses) == 0:
            return
        try:      # checked before anything changes: a broken path must not replace the one being followed
            path = msg_to_scan_path(message)
        except InvalidInput as error:
            rospy.logwarn_throttle(2.0, f"operator: ignored path {message.id}: {error}")
            return
        with self.lock:
            self.path_id, self.finished_since = message.id, None
            self.operator.follow(path, rospy.get_time())
        rospy.loginfo(f"operator: following path {message.id}: {message.description}")

    def _tick(self, _event) -> None:
        now = rospy.Time.now()
        t = now.to_sec()
        frames = self.probe.frames
        with self.lock:     # the pose, the path it belongs to and whether it is due, all of one path
            camera = self.operator.tracked_pose(t) @ self.camera_from_probe
            true_pose = self.operator.true_pose(t)
            path_id, due = self.path_id, False
            if path_id is not None and path_id not in self.confirmed and self.operator.finished(t):
                self.finished_since = self.finished_since or t
                due = t - self.finished_since >= self.confirm_delay
                if due:
                    self.confirmed.add(path_id)
        if not publish_unless_shutdown(self.broadcaster.sendTransform, [
                matrix_to_transform(camera, frames.map, frames.camera, now),
                matrix_to_transform(true_pose, frames.map, self.true_frame, now)]):
            return
        if due:   # not on the timer: the calculation node answers after its next plan, the tf goes on
            threading.Thread(target=self._confirm, args=(path_id,), daemon=True).start()

    def _confirm(self, path_id: int) -> None:
        try:
            answer = self.confirm(path_id=path_id)
            rospy.loginfo(f"operator: confirmed path {path_id}: {answer.message}")
        except (rospy.ServiceException, rospy.ROSException) as error:
            # The calculation node may be restarting: try again after confirm_delay (a confirm names
            # its path, so a late one cannot complete another).
            rospy.logwarn(f"operator: could not confirm path {path_id}: {error}; trying again")
            with self.lock:
                self.confirmed.discard(path_id)
                self.finished_since = None

    def run(self) -> None:
        rospy.Timer(rospy.Duration(1.0 / self.rate), self._tick)
        rospy.spin()


def main() -> None:
    rospy.init_node("operator_node")
    OperatorNode().run()
