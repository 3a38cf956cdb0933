import numpy as np
import pytest

from freehand_us_guide.geometry import (PROBE_TO_IMAGE_ROTATION, ImageGeometry, invert_pose, make_pose,
                                        matrix_from_quaternion, quaternion_from_matrix, rot_x, rot_z,
                                        upright_probe_pose)
from freehand_us_guide.probe import Mount, ProbeSetup


def test_pixel_to_probe_follows_eq_4_3():
    geometry = ImageGeometry(rows=11, columns=5, spacing_u=1e-3, spacing_v=2e-3)
    points = geometry.pixel_to_probe([0, 2, 4], [0, 10, 5])
    np.testing.assert_allclose(points, [[-2e-3, 0, 0], [0, 0, -20e-3], [2e-3, 0, -10e-3]])
    np.testing.assert_allclose(geometry.probe_to_pixel(points), [[0, 0], [2, 10], [4, 5]])


def test_incremental_steps_match_matrix_product_for_a_hand_pose():
    geometry = ImageGeometry(rows=459, columns=394)
    # Probe at (10, -5, -100) mm, yawed 90°: image columns run along map +y, rows down −z.
    pose = make_pose(rot_z(np.pi / 2), [0.01, -0.005, -0.1])
    first, step_u, step_v = geometry.pixel_steps_in_world(pose)
    u, v = 393, 458
    by_steps = first + u * step_u + v * step_v
    by_hand = np.array([0.01, -0.005 + (393 - 196.5) * 1.5e-4, -0.1 - 458 * 1.5e-4])
    np.testing.assert_allclose(by_steps, by_hand, atol=1e-12)
    by_matrix = pose @ np.append(geometry.pixel_to_probe(u, v), 1.0)
    np.testing.assert_allclose(by_steps, by_matrix[:3], atol=1e-12)


def test_tilted_pose_moves_deep_pixels_along_elevation():
    geometry = ImageGeometry()
    pose = upright_probe_pose(0.0, 0.0, -0.1, 0.0, tilt=np.radians(30))
    first, step_u, step_v = geometry.pixel_steps_in_world(pose)
    deep = first + 196.5 * step_u + 400 * step_v
    depth = 400 * 1.5e-4
    np.testing.assert_allclose(deep, [0.0, depth * np.sin(np.radians(30)), -0.1 - depth * np.cos(np.radians(30))],
                               atol=1e-12)


def test_quaternion_round_trip_and_normalisation():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        rotation = matrix_from_quaternion(q)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
        back = quaternion_from_matrix(rotation)
        assert abs(np.linalg.norm(back) - 1.0) < 1e-12
        np.testing.assert_allclose(matrix_from_quaternion(back), rotation, atol=1e-12)


def test_inverse_pose():
    pose = make_pose(rot_x(0.3) @ rot_z(1.1), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(pose @ invert_pose(pose), np.eye(4), atol=1e-12)


def test_mount_is_thesis_eq_4_1():
    matrix = Mount().matrix()
    np.testing.assert_allclose(matrix[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(matrix[:3, 3], [-0.0398, -0.0175, -0.1065])


def test_image_frame_axes():
    # us_image x = probe x, y = −probe z (depth), z = probe y.
    np.testing.assert_allclose(PROBE_TO_IMAGE_ROTATION @ [0, 1, 0], [0, 0, -1])
    assert np.isclose(np.linalg.det(PROBE_TO_IMAGE_ROTATION), 1.0)


@pytest.mark.parametrize("angle", [0.5, 1.0])
def test_curvilinear_fan_mask_opens_with_depth(angle):
    geometry = ImageGeometry(kind="curvilinear", radius=0.04, fan_angle=angle)
    mask = geometry.fan_mask()
    widths = mask.sum(axis=1)
    assert widths[0] < widths[-1]
    assert mask[:, geometry.columns // 2].all()


def test_data_region_limits_the_pixels_with_data_and_is_validated():
    geometry = ImageGeometry(rows=10, columns=20, data_region=(2, 3, 5, 4))
    mask = geometry.fan_mask()
    assert mask.sum() == 20 and mask[3:7, 2:7].all()
    curvilinear = ImageGeometry(rows=100, columns=120, spacing_u=5e-4, spacing_v=5e-4, kind="curvilinear",
                                radius=0.02, fan_angle=1.0)
    cut = ImageGeometry(**{**curvilinear.__dict__, "data_region": (0, 0, 60, 100)})
    np.testing.assert_array_equal(cut.fan_mask(), curvilinear.fan_mask() & (np.arange(120) < 60)[None, :])
    with pytest.raises(ValueError, match="image/data_region/width"):
        ProbeSetup.from_mapping({"image": {"data_region": [300, 0, 200, 10]}})
    with pytest.raises(ValueError, match="image/data_region"):
        ProbeSetup.from_mapping({"image": {"data_region": [0, 0, 10]}})
