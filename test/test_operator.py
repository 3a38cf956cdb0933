"""Simulated operator: follows paths at its speed, stays within its noise, is reproducible."""
import numpy as np
import pytest

from freehand_us_guide.config import from_mapping
from freehand_us_guide.geometry import upright_probe_pose
from freehand_us_guide.planner import Surface
from freehand_us_guide.scan_path import PathKind, ScanPath, rotation_angle
from freehand_us_guide.simulation.operator import OperatorConfig, SimulatedOperator

SKIN = -0.10


def linear_path(y=0.0, x0=-0.04, x1=0.04, count=11):
    poses = [upright_probe_pose(x, y, SKIN, 0.0) for x in np.linspace(x0, x1, count)]
    return ScanPath(id=1, kind=PathKind.LINEAR, poses=np.array(poses), anchor=poses[0])


def fan_path(x=0.01, y=0.02, tilt=0.3, count=7):
    poses = [upright_probe_pose(x, y, SKIN, 0.4, a) for a in np.linspace(-tilt, tilt, count)]
    return ScanPath(id=2, kind=PathKind.FAN, poses=np.array(poses), anchor=poses[count // 2])


def distance_to_segment(points, a, b):
    direction = (b - a) / np.linalg.norm(b - a)
    along = np.clip((points - a) @ direction, 0.0, np.linalg.norm(b - a))
    return np.linalg.norm(points - (a + along[:, None] * direction), axis=1)


def test_follows_a_linear_path_at_its_speed_within_its_noise():
    config = OperatorConfig()
    start = upright_probe_pose(-0.04, 0.02, SKIN, 0.0)
    operator = SimulatedOperator(config, seed=3, start_pose=start)
    path = linear_path()
    operator.follow(path, 10.0)
    expected_end = 10.0 + config.reaction_lag + 0.02 / config.transit_speed + 0.08 / config.speed
    times = np.arange(10.0, expected_end + 1.0, 0.05)
    planned = np.array([operator.planned_pose(t) for t in times])
    true = np.array([operator.true_pose(t) for t in times])
    finished = np.array([operator.finished(t) for t in times])
    assert not finished[times < expected_end - 0.01].any() and finished[times > expected_end + 0.01].all()
    assert np.allclose(planned[0], start) and np.allclose(planned[-1], path.poses[-1])
    # Once on the path the plan lies on it and advances at the configured speed.
    on_path = (times > 10.0 + config.reaction_lag + 0.02 / config.transit_speed + 0.01) & (times < expected_end)
    assert distance_to_segment(planned[on_path, :3, 3], path.poses[0, :3, 3], path.poses[-1, :3, 3]).max() < 1e-9
    velocity = np.diff(planned[on_path, 0, 3]) / np.diff(times[on_path])
    assert np.allclose(velocity, config.speed, rtol=1e-6)
    # The hand wanders along the skin, presses but never lifts, and wobbles, within its noise.
    error = true[:, :3, 3] - planned[:, :3, 3]
    lateral = np.linalg.norm(error[:, :2], axis=1)
    assert lateral.max() <= 4.5 * np.sqrt(2) * config.hand_noise_position
    assert 0.3 * config.hand_noise_position < np.sqrt(np.mean(error[:, 0] ** 2)) < 2.0 * config.hand_noise_position
    assert error[:, 2].max() <= 0.0 and error[:, 2].min() >= -4.5 * config.hand_noise_press
    wobble = rotation_angle(planned[:, :3, :3], true[:, :3, :3])
    assert wobble.max() <= 4.5 * np.sqrt(3) * config.hand_noise_angle
    # The tracker adds jitter and a drift that grows like a random walk.
    tracked = np.array([operator.tracked_pose(t) for t in times])
    elapsed = times[-1] - 10.0
    bound = 4.5 * np.sqrt(3) * (config.tracker_noise_position + config.tracker_drift_position * np.sqrt(elapsed))
    assert np.linalg.norm(tracked[:, :3, 3] - true[:, :3, 3], axis=1).max() <= bound
    assert np.all(np.linalg.norm(tracked[:, :3, 3] - true[:, :3, 3], axis=1) > 0.0)


def test_same_seed_same_trajectory_whatever_the_query_rate():
    config = OperatorConfig()
    start = upright_probe_pose(0.0, 0.0, SKIN, 0.0)
    dense, sparse, other = (SimulatedOperator(config, seed, start) for seed in (7, 7, 8))
    for operator in (dense, sparse, other):
        operator.follow(linear_path(), 0.0)
    common = np.arange(0.0, 12.0, 0.2)
    dense_poses = {}
    for t in np.arange(0.0, 12.0, 0.05):
        pose = dense.tracked_pose(t)
        dense_poses[round(t, 6)] = pose
    sparse_poses = np.array([sparse.tracked_pose(t) for t in common])
    assert np.allclose(sparse_poses, np.array([dense_poses[round(t, 6)] for t in common]))
    other_poses = np.array([other.tracked_pose(t) for t in common])
    assert np.abs(other_poses[:, :3, 3] - sparse_poses[:, :3, 3]).max() > 1e-4


def test_fan_rotates_about_the_contact_line():
    config = OperatorConfig()
    path = fan_path()
    operator = SimulatedOperator(config, 1, path.poses[0])
    operator.follow(path, 0.0)
    end = config.reaction_lag + 0.6 / config.angular_speed
    times = np.linspace(config.reaction_lag, end, 40)
    planned = np.array([operator.planned_pose(t) for t in times])
    assert np.allclose(planned[:, :3, 3], path.poses[0, :3, 3])
    assert np.allclose(planned[:, :3, 0], path.poses[0, :3, 0])            # the array axis stays put
    tilt = rotation_angle(path.poses[0, :3, :3], planned[:, :3, :3])
    assert np.allclose(tilt, np.linspace(0.0, 0.6, 40), atol=1e-6)         # slerp at angular speed
    assert not operator.finished(end - 0.05) and operator.finished(end + 0.01)


def test_lifted_transit_breaks_contact_between_paths():
    config = OperatorConfig(transit_mode="lifted", lifted_height=0.02)
    operator = SimulatedOperator(config, 2, upright_probe_pose(-0.04, 0.03, SKIN, 0.0))
    path = linear_path(y=-0.03)
    operator.follow(path, 5.0)
    lift_time = config.lifted_height / config.transit_speed
    move_time = 0.06 / config.transit_speed
    t_mid = 5.0 + config.reaction_lag + lift_time + move_time / 2.0
    assert operator.in_contact(5.0 + config.reaction_lag)
    assert not operator.in_contact(t_mid)
    assert operator.planned_pose(t_mid)[2, 3] == pytest.approx(SKIN + config.lifted_height)
    arrive = 5.0 + config.reaction_lag + 2 * lift_time + move_time
    assert operator.in_contact(arrive + 0.01)
    assert np.allclose(operator.planned_pose(arrive), path.poses[0])
    # Contact transit never leaves the skin.
    sliding = SimulatedOperator(OperatorConfig(), 2, upright_probe_pose(-0.04, 0.03, SKIN, 0.0))
    sliding.follow(path, 5.0)
    assert all(sliding.in_contact(t) for t in np.arange(5.0, 20.0, 0.25))


def test_new_path_starts_from_where_the_hand_is():
    config = OperatorConfig(reaction_lag=0.0)
    operator = SimulatedOperator(config, 4, linear_path().poses[0])
    operator.follow(linear_path(), 0.0)
    halfway = operator.planned_pose(5.0)
    operator.follow(linear_path(y=0.03), 5.0)
    assert np.allclose(operator.planned_pose(5.0), halfway)


def test_idle_operator_holds_its_start_pose():
    start = upright_probe_pose(0.01, 0.0, SKIN, 0.2)
    operator = SimulatedOperator(OperatorConfig(), 0, start)
    assert operator.finished(0.0) and operator.in_contact(0.0)
    assert np.allclose(operator.planned_pose(3.0), start)


def test_operator_config_validation():
    with pytest.raises(ValueError, match="transit_mode"):
        OperatorConfig(transit_mode="flying").validate()
    with pytest.raises(ValueError, match="speed"):
        OperatorConfig(speed=0.0).validate()
    with pytest.raises(ValueError, match="unknown"):
        from_mapping(OperatorConfig, {"patience": 1.0}, "operator")


def test_the_hand_keeps_the_face_on_a_flat_skin_whatever_height_the_path_gives():
    """A REFINE pose the guide put on a skin estimated from drifting tracker poses sat 1.7 mm
    above the phantom's (blurred_phase rostest, seed 1); followed literally, the face hovered over
    the 1 mm coupling gap and its images were blank."""
    still = OperatorConfig(hand_noise_angle=0.0, hand_noise_press=0.0, hand_noise_position=0.0)
    hovering = upright_probe_pose(0.01, 0.02, SKIN + 0.0017, 0.3, tilt=0.7)
    operator = SimulatedOperator(still, 1, hovering, skin=Surface.flat(SKIN))
    pose = operator.true_pose(0.0)
    assert pose[2, 3] == pytest.approx(SKIN, abs=1e-12)
    assert np.allclose(pose[:2, 3], hovering[:2, 3]) and np.allclose(pose[:3, :3], hovering[:3, :3])
    # Without the skin the path's height is kept; pressing goes only into the skin.
    assert SimulatedOperator(still, 1, hovering).true_pose(0.0)[2, 3] == pytest.approx(SKIN + 0.0017)
    pressing = SimulatedOperator(OperatorConfig(), 1, hovering, skin=Surface.flat(SKIN))
    assert all(pressing.true_pose(t)[2, 3] <= SKIN for t in np.arange(0.0, 5.0, 0.1))
