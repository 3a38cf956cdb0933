import numpy as np

from freehand_us_guide import voxel_state
from freehand_us_guide.scoring import blocked_after_obstacle, cell_weights, ray_gain


def test_cell_weights_eq_3_1():
    state = np.array([voxel_state.UNKNOWN, voxel_state.UNKNOWN, voxel_state.BACKGROUND, voxel_state.OBSTACLE])
    priority = np.array([False, True, True, False])
    np.testing.assert_allclose(cell_weights(state, priority, 1.0, 2.0), [1.0, 2.0, 0.0, 0.0])


def test_ray_gain_counts_until_the_obstacle_then_penalises():
    weights = np.array([[1, 1, 0, 1, 1, 1], [1, 1, 1, 1, 1, 1]], dtype=float)
    obstacle = np.array([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 0]], dtype=bool)
    np.testing.assert_allclose(ray_gain(weights, obstacle, -100.0), [2.0 - 100.0, 6.0])


def test_shadow_starts_behind_the_obstacle():
    obstacle = np.array([0, 1, 0, 0], dtype=bool)
    assert blocked_after_obstacle(obstacle).tolist() == [False, False, True, True]
