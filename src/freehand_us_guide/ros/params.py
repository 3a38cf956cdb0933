"""The one place where ROS parameters become the core's configs; validated at start."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import rospy

from ..config import from_mapping
from ..image_analysis import AnalysisConfig
from ..operator_time import OperatorTimeConfig
from ..planner import PlannerConfig
from ..probe import ProbeSetup
from ..scan_speed import SpeedConfig
from ..session import SessionConfig
from ..skin import SkinConfig
from ..validation import check_range
from ..voxel_map import RoiConfig


@dataclass(frozen=True)
class CalculationNodeConfig:
    tf_timeout: float = 0.3          # s an image waits for its pose, from its arrival and from its stamp
    max_tf_gap: float = 0.5          # s without a tracker sample across which no pose is interpolated
    max_future: float = 0.5          # s an image or a transform may be stamped ahead of the node's clock
    queue_size: int = 2000
    queue_bytes: int = 256 * 2 ** 20  # bytes of queued images at most (the oldest go first)
    max_pose_distance: float = 0.1
    status_rate: float = 2.0
    marker_rate: float = 2.0
    blurred_queries: int = 5000
    estimator_timeout: float = 2.0
    results_dir: str = ""            # where summary.json and the coverage plot go when DONE
    map_dir: str = ""                # voxel map snapshots after each path ("": results_dir/maps, or none)
    time_offset: float = 0.0         # s, the pose is looked up at image stamp + time_offset
    roi_auto: bool = False           # place the region of interest around the first frames' sweep
    roi_auto_frames: int = 300       # frames that decide the automatic region of interest
    roi_auto_idle: float = 1.0       # s without a new image that also decides it (a recording ended)
    roi_auto_margin: float = 0.01    # m added around the sweep on every side
    map_period: float = 2.0          # s between guide/voxel_map clouds (only while subscribed; 0: never)
    session_dir: str = ""            # state and recording ("": a new folder in ~/.ros/freehand_us_guide/sessions)
    resume: str = ""                 # a session folder of an earlier run to continue ("" or "false": fresh)
    save_period: float = 5.0         # s between state saves (and after every path)

    def validate(self) -> None:
        check_range("node/tf_timeout", self.tf_timeout, 0.0, 10.0)
        check_range("node/max_tf_gap", self.max_tf_gap, 0.001, 10.0)
        check_range("node/max_future", self.max_future, 0.0, 10.0)
        check_range("node/queue_bytes", self.queue_bytes, 2 ** 20, 2 ** 34)
        check_range("node/save_period", self.save_period, 0.5, 3600.0)
        check_range("node/queue_size", self.queue_size, 1, 100000)
        check_range("node/max_pose_distance", self.max_pose_distance, 0.0, 10.0)
        check_range("node/status_rate", self.status_rate, 0.1, 50.0)
        check_range("node/marker_rate", self.marker_rate, 0.1, 5.0)
        check_range("node/blurred_queries", self.blurred_queries, 1, 100000)
        check_range("node/estimator_timeout", self.estimator_timeout, 0.0, 60.0)
        check_range("node/time_offset", self.time_offset, -5.0, 5.0)
        check_range("node/roi_auto_frames", self.roi_auto_frames, 1, 100000)
        check_range("node/roi_auto_idle", self.roi_auto_idle, 0.05, 600.0)
        check_range("node/roi_auto_margin", self.roi_auto_margin, 0.0, 0.5)
        check_range("node/map_period", self.map_period, 0.0, 600.0)
        if not isinstance(self.roi_auto, bool):
            raise ValueError(f"parameter 'node/roi_auto' = {self.roi_auto!r} must be true or false")


@dataclass(frozen=True)
class CalculationConfig:
    roi: RoiConfig = field(default_factory=RoiConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    session: SessionConfig = field(default_factory=SessionConfig)
    operator_time: OperatorTimeConfig = field(default_factory=OperatorTimeConfig)
    speed: SpeedConfig = field(default_factory=SpeedConfig)
    skin: SkinConfig = field(default_factory=SkinConfig)
    node: CalculationNodeConfig = field(default_factory=CalculationNodeConfig)


def calculation_config(params: Mapping[str, Any]) -> CalculationConfig:
    """CalculationConfig from the node's private parameters (a plain mapping, testable without ROS)."""
    return from_mapping(CalculationConfig, params, "~")


def read_config(builder, namespace: str = "~"):
    """Build a config from the parameters under ``namespace``; on a bad value log which and exit."""
    try:
        return builder(rospy.get_param(namespace, {}))
    except ValueError as error:
        rospy.logfatal(f"{rospy.get_name()}: {error}")
        raise SystemExit(2) from error


def read_probe_setup() -> ProbeSetup:
    """The shared probe setup, loaded from config/probe.yaml into the ``probe`` namespace."""
    return read_config(ProbeSetup.from_mapping, "probe")
