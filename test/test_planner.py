import math

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry
from freehand_us_guide.planner import Planner, PlannerConfig, tilt_angle
from freehand_us_guide.scan_path import PathKind
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

GEOMETRY = ImageGeometry()


def known_map(voxel_size=0.002):
    voxel_map = VoxelMap(RoiConfig(voxel_size=voxel_size))
    voxel_map.state[:] = voxel_state.BACKGROUND
    return voxel_map


def test_column_scores_follow_eq_3_1():
    voxel_map = known_map(0.005)
    planner = Planner(GEOMETRY)
    voxel_map.state[3, 4, :] = voxel_state.UNKNOWN                     # 12 unknown voxels: +12
    voxel_map.state[5, 5, 6:] = voxel_state.UNKNOWN                    # 6 unknown above an obstacle …
    voxel_map.state[5, 5, 5] = voxel_state.OBSTACLE                    # … then −100 and stop
    voxel_map.state[5, 5, :5] = voxel_state.UNKNOWN                    # hidden: not counted
    fine = planner.layers(voxel_map)[-1]
    assert fine.gain[3, 4] == pytest.approx(12.0)
    assert fine.gain[5, 5] == pytest.approx(6.0 - 100.0)
    assert fine.gain[0, 0] == 0.0


def test_priority_voxels_score_higher():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005, priority_boxes=((0.0, 0.0, -0.16, 0.06, 0.06, -0.10),)))
    planner = Planner(GEOMETRY)
    fine = planner.layers(voxel_map)[-1]
    assert fine.gain[20, 20] == pytest.approx(2.0 * 12)
    assert fine.gain[2, 2] == pytest.approx(12)


def test_search_finds_the_unknown_slab():
    voxel_map = known_map()
    # An unknown slab along y at x ≈ 30 mm: the best image plane lies along it (yaw 90°).
    voxel_map.state[44:46, 10:50, :] = voxel_state.UNKNOWN
    planner = Planner(GEOMETRY)
    best = planner.best_candidate(voxel_map)
    assert best.x == pytest.approx(0.030, abs=0.003)
    assert abs(best.y) <= 0.0125                          # the 59 mm image fits inside the 80 mm slab
    assert abs(math.degrees(best.yaw) - 90.0) <= 6.0
    exhaustive = planner.best_candidate(voxel_map, multi_resolution=False)
    assert best.score >= 0.95 * exhaustive.score


def test_column_through_obstacle_scores_negative_and_search_avoids_it():
    voxel_map = known_map()
    voxel_map.state[:, :, :] = voxel_state.UNKNOWN
    voxel_map.state[:, 25:35, 25] = voxel_state.OBSTACLE   # a bar along x at y ≈ 0, 10 mm deep
    planner = Planner(GEOMETRY)
    fine = planner.layers(voxel_map)[-1]
    assert (fine.gain[:, 25:35] < 0).all()
    best = planner.best_candidate(voxel_map)
    assert abs(best.y) > 0.01                              # not on the bar


def test_continuity_prefers_the_nearer_of_two_equal_regions():
    voxel_map = known_map()
    voxel_map.state[10:12, 20:40, :] = voxel_state.UNKNOWN    # x ≈ −38 mm
    voxel_map.state[48:50, 20:40, :] = voxel_state.UNKNOWN    # x ≈ +38 mm
    planner = Planner(GEOMETRY)
    assert planner.best_candidate(voxel_map, previous=np.array([0.04, 0.0])).x > 0
    assert planner.best_candidate(voxel_map, previous=np.array([-0.04, 0.0])).x < 0


def test_fan_beats_linear_where_only_tilted_beams_reach():
    voxel_map = known_map()
    # Unknown voxels under a wide obstacle plate: straight beams stop at the plate, tilted ones pass beside it.
    voxel_map.state[:, 22:38, 20] = voxel_state.OBSTACLE
    voxel_map.state[:, 26:34, 5:20] = voxel_state.UNKNOWN
    planner = Planner(GEOMETRY)
    path = planner.next_path(voxel_map, path_id=1)
    assert path is not None and path.kind == PathKind.FAN
    tilts = [abs(tilt_angle(p)) for p in path.poses]
    assert max(tilts) > math.radians(20)
    linear_poses, linear_gain = planner.sweep(voxel_map, planner.best_candidate(voxel_map), PathKind.LINEAR)
    assert path.expected_gain > linear_gain


def test_sweep_counts_each_voxel_once_and_trims_empty_ends():
    voxel_map = known_map()
    voxel_map.state[28:32, 29:31, :] = voxel_state.UNKNOWN    # 4 × 2 × 30 = 240 voxels
    planner = Planner(GEOMETRY)
    best = planner.best_candidate(voxel_map)
    poses, gain = planner.sweep(voxel_map, best, PathKind.LINEAR)
    assert gain == pytest.approx(240.0)
    assert len(poses) < 2 * planner.config.sweep_steps + 1


def test_no_path_when_nothing_is_left():
    assert Planner(GEOMETRY).next_path(known_map(), path_id=3) is None


def test_initial_scan_covers_the_roi_width():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    path = Planner(GEOMETRY).initial_scan(voxel_map)
    xs = np.unique(np.round(path.poses[:, 0, 3], 4))
    assert len(xs) == 3
    assert xs.min() - GEOMETRY.width / 2 <= -0.06 + 0.005 and xs.max() + GEOMETRY.width / 2 >= 0.06 - 0.005
    assert np.allclose(path.poses[:, 2, 3], voxel_map.top_z)


def test_config_validation_names_the_parameter():
    with pytest.raises(ValueError, match="layers"):
        PlannerConfig(layers=(1, 2)).validate()
    with pytest.raises(ValueError, match="fan_step"):
        PlannerConfig(fan_step=1.0).validate()
