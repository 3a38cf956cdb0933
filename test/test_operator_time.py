"""The operator-time model: a path's expected duration, and the simulated operator agreeing with it."""
import math

import numpy as np
import pytest

from freehand_us_guide.geometry import make_pose, rot_x, rot_z
from freehand_us_guide.operator_time import OperatorTimeConfig, move_durations, path_duration
from freehand_us_guide.scan_path import PathKind, ScanPath
from freehand_us_guide.simulation.operator import OperatorConfig, SimulatedOperator

CONFIG = OperatorTimeConfig()


def pose(x=0.0, y=0.0, yaw=0.0, tilt=0.0):
    return make_pose(rot_z(yaw) @ rot_x(tilt), np.array([x, y, -0.1]))


def test_linear_sweep_takes_its_length_at_the_operator_speed():
    poses = np.array([pose(y=y) for y in np.linspace(-0.02, 0.02, 41)])
    assert path_duration(poses, None, CONFIG) == pytest.approx(CONFIG.reaction_time + 0.04 / CONFIG.speed)


def test_fan_takes_its_angle_at_the_angular_speed():
    tilts = np.radians(np.arange(-60, 61, 5))
    poses = np.array([pose(tilt=t) for t in tilts])
    assert path_duration(poses, None, CONFIG) == pytest.approx(
        CONFIG.reaction_time + math.radians(120) / CONFIG.angular_speed)


def test_move_to_the_start_is_at_transit_speed_or_rotation_whichever_is_slower():
    far = move_durations(pose(), pose(x=0.05), CONFIG.transit_speed, CONFIG.angular_speed)
    assert far == pytest.approx(0.05 / CONFIG.transit_speed)
    turn = move_durations(pose(), pose(x=0.001, yaw=math.pi / 2), CONFIG.transit_speed, CONFIG.angular_speed)
    assert turn == pytest.approx((math.pi / 2) / CONFIG.angular_speed)
    poses = np.array([pose(x=0.05, y=y) for y in np.linspace(0.0, 0.01, 11)])
    assert path_duration(poses, pose(), CONFIG) == pytest.approx(
        path_duration(poses, None, CONFIG) + 0.05 / CONFIG.transit_speed)


def test_simulated_operator_takes_the_expected_time():
    """With the model's settings, the simulated operator finishes a path when the model says."""
    operator_config = OperatorConfig()
    config = OperatorTimeConfig(operator_config.speed, operator_config.angular_speed,
                                operator_config.transit_speed, operator_config.reaction_lag)
    start = pose(x=-0.03)
    operator = SimulatedOperator(operator_config, seed=1, start_pose=start)
    poses = np.array([pose(0.01, 0.0, 0.3, t) for t in np.radians(np.arange(-30, 31, 5))])
    operator.follow(ScanPath(1, PathKind.FAN, poses, poses[0]), 100.0)
    expected = path_duration(poses, start, config)
    assert not operator.finished(100.0 + expected - 0.01)
    assert operator.finished(100.0 + expected + 1e-6)


@pytest.mark.parametrize("name, value", [("speed", 0.0), ("angular_speed", -1.0), ("transit_speed", 1.0),
                                         ("reaction_time", -0.1)])
def test_out_of_range_settings_name_the_parameter(name, value):
    with pytest.raises(ValueError, match=f"operator_time/{name}"):
        OperatorTimeConfig(**{name: value}).validate()
