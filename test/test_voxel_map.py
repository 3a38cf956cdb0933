import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.config import from_mapping
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap


def test_thesis_roi_at_1mm_has_864000_voxels():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.001))
    assert voxel_map.shape == (120, 120, 60)
    assert voxel_map.size == 864_000
    np.testing.assert_allclose(voxel_map.origin, [-0.06, -0.06, -0.16])
    assert voxel_map.top_z == pytest.approx(-0.10)


def test_index_of_points_and_back():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    points = np.array([[-0.0599, -0.0599, -0.1599], [0.0599, 0.0599, -0.1001], [0.0, 0.0, -0.13], [0.07, 0, -0.13]])
    flat, inside = voxel_map.index_of(points)
    assert inside.tolist() == [True, True, True, False]
    assert flat[0] == 0
    assert flat[1] == voxel_map.size - 1
    ijk = np.unravel_index(flat[2], voxel_map.shape)
    assert ijk == (30, 30, 15)
    np.testing.assert_allclose(voxel_map.centers_of(flat[:3]),
                               [[-0.059, -0.059, -0.159], [0.059, 0.059, -0.101], [0.001, 0.001, -0.129]])


def test_counts_and_coverage():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    voxel_map.state[:12] = voxel_state.BACKGROUND
    voxel_map.state[0, 0, 0] = voxel_state.OBSTACLE
    voxel_map.blurred[1, 1, 1] = True
    voxel_map.weak[2, 1, 1] = voxel_map.weak[3, 1, 1] = True
    counts = voxel_map.counts()
    assert counts["background"] == voxel_map.size // 2 - 1
    assert counts["obstacle"] == 1
    assert counts["blurred"] == 1 and counts["weak"] == 2
    assert voxel_map.coverage() == pytest.approx(0.5)


def test_priority_box_marks_voxels():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.01, priority_boxes=((0.0, 0.0, -0.16, 0.06, 0.06, -0.10),)))
    assert voxel_map.priority.sum() == 6 * 6 * 6


def test_inclusion_boundary_is_the_shell():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[8:14, 8:14, 4:10] = voxel_state.INCLUSION
    assert len(voxel_map.inclusion_boundary()) == 6 ** 3 - 4 ** 3


def test_roi_parameters_are_validated_with_their_names():
    with pytest.raises(ValueError, match="roi/voxel_size"):
        from_mapping(RoiConfig, {"voxel_size": 0.5}, "roi")
    with pytest.raises(ValueError, match="roi/voxel_sise"):
        from_mapping(RoiConfig, {"voxel_sise": 0.002}, "roi")
