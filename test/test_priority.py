"""The priority map of Algorithm 2 (VoxelMap.update_priority) and what it does to the planner."""
import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry
from freehand_us_guide.planner import Planner
from freehand_us_guide.session import GuideSession, SessionConfig
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap


def map_with_unknown(voxel_size=0.002, **roi):
    voxel_map = VoxelMap(RoiConfig(voxel_size=voxel_size, **roi))
    voxel_map.state[:] = voxel_state.UNKNOWN
    return voxel_map


def test_priority_rises_under_a_known_obstacle_and_stays_off_beside_it():
    voxel_map = map_with_unknown()
    voxel_map.state[10:20, 30:40, 18] = voxel_state.OBSTACLE              # a plate 22 mm deep
    voxel_map.state[10:20, 30:40, 19:] = voxel_state.BACKGROUND           # seen above it
    voxel_map.update_priority(0.003)
    below = np.zeros(voxel_map.shape, dtype=bool)
    below[10:20, 30:40, :18] = True
    assert voxel_map.priority[below].all()                                # 10 × 10 × 18 voxels
    assert voxel_map.priority.sum() == 10 * 10 * 18                       # nothing else: no inclusion, no box


def test_priority_rises_next_to_an_inclusion_within_the_margin():
    voxel_map = map_with_unknown()
    voxel_map.state[20:25, 20:25, 10:15] = voxel_state.INCLUSION
    voxel_map.update_priority(0.004)                                      # two voxels at 2 mm
    expected = np.zeros(voxel_map.shape, dtype=bool)
    expected[18:27, 18:27, 8:17] = True                                   # the cube grown by 2
    expected[20:25, 20:25, 10:15] = False                                 # the inclusion itself is known
    np.testing.assert_array_equal(voxel_map.priority, expected)
    assert voxel_map.priority.sum() == 9 ** 3 - 5 ** 3


def test_known_voxels_never_weigh_more_and_the_boxes_stay():
    voxel_map = map_with_unknown(priority_boxes=((-0.06, -0.06, -0.16, -0.05, -0.05, -0.10),))
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[30, 30, 10] = voxel_state.OBSTACLE
    voxel_map.state[40, 40, 10] = voxel_state.INCLUSION
    voxel_map.update_priority(0.003)
    boxes = VoxelMap(voxel_map.config).priority
    assert boxes.sum() == 5 * 5 * 30
    np.testing.assert_array_equal(voxel_map.priority, boxes)              # all known: only the box is left
    voxel_map.state[30, 30, :10] = voxel_state.UNKNOWN                    # under the obstacle, unknown again
    voxel_map.update_priority(0.003)
    assert voxel_map.priority.sum() == 5 * 5 * 30 + 10


def test_the_planner_goes_under_the_obstacle_once_the_priority_map_is_updated():
    # Two unknown patches the same size: one under an obstacle, one in the open; the open one is
    # nearer the last anchor. With the priority map the shadowed one wins.
    voxel_map = map_with_unknown()
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[8:10, 20:40, 20] = voxel_state.OBSTACLE              # a 4 mm bar along y at x ≈ −42 mm
    voxel_map.state[8:10, 20:40, 5:20] = voxel_state.UNKNOWN              # its shadow, 600 voxels
    voxel_map.state[48:50, 20:40, 5:20] = voxel_state.UNKNOWN             # open, at x ≈ +38 mm, 600 voxels
    planner = Planner(ImageGeometry())
    previous = planner.surface_pose(0.01, 0.0, 0.0, voxel_map)
    before = planner.next_path(voxel_map, 1, previous)
    voxel_map.update_priority(planner.config.priority_margin)
    after = planner.next_path(voxel_map, 1, previous)
    assert before.anchor[0, 3] > 0.02                                     # the open patch
    assert after.anchor[0, 3] < -0.02                                     # under the bar
    shadow = np.zeros(voxel_map.shape, dtype=bool)
    shadow[8:10, 20:40, 5:20] = True
    seen = shadow.reshape(-1)[planner.visible_indices(voxel_map, after.poses)].sum()
    assert seen > 0.5 * shadow.sum()


def test_the_session_updates_the_priority_map_when_it_plans():
    voxel_map = map_with_unknown(0.005)
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[8:12, 8:12, 6] = voxel_state.OBSTACLE
    voxel_map.state[8:12, 8:12, :6] = voxel_state.UNKNOWN
    session = GuideSession(voxel_map, Planner(ImageGeometry()), SessionConfig())
    path = session.start()
    assert not voxel_map.priority.any()
    for pose in path.poses:
        session.observe_pose(pose)
    session.complete_current("tracking")
    assert voxel_map.priority.sum() == 4 * 4 * 6
    assert session.records[-1].planning_time > 0.0


@pytest.mark.parametrize("voxel_size", [0.001, 0.002, 0.005])
def test_a_margin_below_one_voxel_still_marks_the_neighbours(voxel_size):
    voxel_map = map_with_unknown(voxel_size)
    centre = tuple(n // 2 for n in voxel_map.shape)
    voxel_map.state[centre] = voxel_state.INCLUSION
    voxel_map.update_priority(0.0)
    assert voxel_map.priority.sum() == 26
