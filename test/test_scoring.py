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


def test_weight_table_is_cell_weights_of_every_state_and_priority():
    from freehand_us_guide.scoring import STATE_COUNT, weight_table
    table = weight_table(1.0, 3.0)
    for state in range(STATE_COUNT):
        for priority in (False, True):
            expected = cell_weights(np.array([state], np.uint8), np.array([priority]), 1.0, 3.0)[0]
            assert table[state + STATE_COUNT * priority] == expected
    assert table[int(voxel_state.UNKNOWN) + STATE_COUNT] == 3.0 and table[int(voxel_state.BACKGROUND)] == 0.0


def test_column_gains_are_ray_gain_marched_down_between_top_and_bottom():
    from freehand_us_guide.scoring import column_gains, weight_table
    rng = np.random.default_rng(3)
    state = rng.choice(np.array([0, 0, 1, 2, 3], np.uint8), size=(7, 6, 20), p=[0.5, 0.2, 0.15, 0.1, 0.05])
    priority = rng.random(state.shape) < 0.3
    top = rng.integers(-1, 20, size=(7, 6))
    bottom = np.minimum(rng.integers(0, 12, size=(7, 6)), np.maximum(top, 0))
    gain, visible = column_gains(state, priority.view(np.uint8), top, bottom, weight_table(1.0, 2.0), -100.0)
    weights = cell_weights(state, priority, 1.0, 2.0)
    for ix in range(7):
        for iy in range(6):
            cells = np.arange(top[ix, iy], bottom[ix, iy] - 1, -1)       # downward, empty when top < 0
            w, o = weights[ix, iy, cells], state[ix, iy, cells] == voxel_state.OBSTACLE
            expected = ray_gain(w, o, -100.0) if w.size else 0.0
            assert gain[ix, iy] == expected
            assert visible[ix, iy] == expected + (100.0 if o.any() else 0.0)


def test_column_that_starts_on_an_obstacle_gains_only_the_penalty():
    from freehand_us_guide.scoring import column_gains, weight_table
    state = np.zeros((1, 1, 5), np.uint8)
    state[0, 0, 4] = voxel_state.OBSTACLE
    gain, visible = column_gains(state, np.zeros_like(state), np.array([[4]]), np.array([[0]]),
                                 weight_table(1.0, 2.0), -100.0)
    assert gain[0, 0] == -100.0 and visible[0, 0] == 0.0


def test_an_upright_beam_template_walks_the_column_down_to_the_image_depth():
    from freehand_us_guide.scoring import beam_template
    template = beam_template(np.array([0.0, 0.0, -1.0]), 0.001, 0.0687)
    np.testing.assert_array_equal(template, np.stack([np.zeros(69), np.zeros(69), -np.arange(69)], axis=1))
    assert len(beam_template(np.array([0.0, 0.0, -1.0]), 0.002, 0.0687)) == 0.0687 // 0.002 + 1   # column_gains' depth


def test_a_tilted_beam_template_crosses_each_voxel_once_as_the_half_voxel_march_does():
    from freehand_us_guide.scoring import beam_template
    tilt = np.radians(50.0)
    direction = np.array([0.0, np.sin(tilt), -np.cos(tilt)])
    template = beam_template(direction, 0.002, 0.06)
    assert (np.abs(np.diff(template, axis=0)).max(axis=1) == 1).all()        # neighbours, never repeated
    assert (np.diff(template[:, 2]) <= 0).all() and (np.diff(template[:, 1]) >= 0).all()
    end = np.floor([0.5, 0.5, 1.0] + (0.06 / 0.001 - 1) * 0.5 * direction).astype(int)   # the last half-voxel sample
    np.testing.assert_array_equal(template[-1], end)
    assert template[:, 1].max() == 23 and template[:, 2].min() == -18    # last sample at 59 mm: 45 across, 38 deep


def test_beam_gain_is_ray_gain_of_the_voxels_its_template_crosses():
    from freehand_us_guide.scoring import STATE_COUNT, beam_gain, beam_template, weight_table
    rng = np.random.default_rng(5)
    state = rng.choice(np.array([0, 0, 0, 1, 2, 3], np.uint8), size=(12, 12, 16), p=[0.4, 0.2, 0.1, 0.15, 0.1, 0.05])
    priority = rng.random(state.shape) < 0.3
    table = weight_table(1.0, 2.0)
    codes = state + np.uint8(STATE_COUNT) * priority.view(np.uint8)
    signed = table.copy()
    signed[[3, 3 + STATE_COUNT]] = -1.0                      # the obstacle codes
    top = np.full((12, 12), 15, np.int64)
    tilt, yaw = np.radians(35.0), np.radians(70.0)
    template = beam_template(np.array([-np.sin(yaw) * np.sin(tilt), np.cos(yaw) * np.sin(tilt), -np.cos(tilt)]),
                             1.0, 20.0)
    for ix0, iy0 in [(0, 0), (5, 3), (11, 2), (-3, 4), (7, 11)]:
        cells = template + [ix0, iy0, 15]
        inside = ((cells >= 0) & (cells < state.shape)).all(axis=1)
        cells = cells[inside]
        weights = cell_weights(state, priority, 1.0, 2.0)[tuple(cells.T)]
        obstacle = state[tuple(cells.T)] == voxel_state.OBSTACLE
        expected = ray_gain(weights, obstacle, -100.0) if len(cells) else 0.0
        assert beam_gain(codes, signed, top, template, 0, len(template), ix0, iy0, -100.0) == expected
