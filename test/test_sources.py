"""ROS-free pieces of the real sources: calculation_node's new parameters, the level rotation of
a recording, the labelled voxel cloud, ASCII guidance texts and the venv import's message."""
import numpy as np
import pytest

pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")

from freehand_us_guide.geometry import make_pose, rot_x, rot_y  # noqa: E402
from freehand_us_guide.ros.conversions import labelled_cloud  # noqa: E402
from freehand_us_guide.ros.igtl_bridge import ascii_text  # noqa: E402
from freehand_us_guide.ros.params import calculation_config  # noqa: E402
from freehand_us_guide.ros.sources import level_rotation  # noqa: E402
from freehand_us_guide.ros.venv import import_from_venv  # noqa: E402


def test_new_node_parameters_have_defaults_and_ranges():
    node = calculation_config({}).node
    assert (node.time_offset, node.roi_auto, node.roi_auto_frames, node.roi_auto_idle, node.roi_auto_margin,
            node.map_period) == (0.0, False, 300, 1.0, 0.01, 2.0)
    assert calculation_config({"node": {"time_offset": -0.25, "roi_auto": True}}).node.time_offset == -0.25
    for name, value in [("time_offset", 7.0), ("roi_auto_frames", 0), ("roi_auto_idle", 0.0),
                        ("roi_auto_margin", -0.1), ("map_period", -1.0)]:
        with pytest.raises(ValueError, match=f"node/{name}"):
            calculation_config({"node": {name: value}})
    with pytest.raises(ValueError, match="node/roi_auto"):
        calculation_config({"node": {"roi_auto": "yes"}})


@pytest.mark.parametrize("rotation", [np.eye(3), rot_x(np.pi), rot_x(2.5) @ rot_y(0.4), rot_y(-1.2)])
def test_level_rotation_turns_the_mean_handle_axis_up(rotation):
    poses = np.array([make_pose(rotation @ rot_x(t), [0, 0, 0]) for t in (-0.05, 0.0, 0.05)])
    level = level_rotation(poses)
    axis = (level[:3, :3] @ poses[:, :3, 2].T).mean(axis=1)
    np.testing.assert_allclose(axis / np.linalg.norm(axis), [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(level[:3, :3] @ level[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(level[:3, :3]) == pytest.approx(1.0)


def test_labelled_cloud_carries_points_and_labels():
    points = np.array([[0.001, 0.002, -0.1], [0.003, 0.002, -0.1]])
    cloud = labelled_cloud(points, np.array([2, 5]), "map", 0)
    assert (cloud.width, cloud.point_step, [f.name for f in cloud.fields]) == (2, 16, ["x", "y", "z", "label"])
    data = np.frombuffer(cloud.data, dtype=np.float32).reshape(2, 4)
    np.testing.assert_allclose(data[:, :3], points, rtol=1e-6)
    assert data[:, 3].tolist() == [2.0, 5.0]


def test_guidance_text_is_ascii():
    assert ascii_text("linear sweep: 30 mm along +y/−y, 5° × 2 → ≤ 3") == \
        "linear sweep: 30 mm along +y/-y, 5 deg x 2 -> <= 3"
    assert ascii_text("naïve").isascii()


def test_missing_pypi_package_names_make_deps():
    with pytest.raises(ImportError, match="make deps"):
        import_from_venv("freehand_us_guide_no_such_package")
