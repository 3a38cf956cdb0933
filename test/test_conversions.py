"""Message conversions (needs the generated messages: runs inside the catkin workspace)."""
import math

import numpy as np
import pytest

pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")

from geometry_msgs.msg import Transform  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from freehand_us_guide.geometry import make_pose, rot_x, rot_z  # noqa: E402
from freehand_us_guide.ros import conversions  # noqa: E402
from freehand_us_guide.scan_path import PathKind, ScanPath  # noqa: E402


def test_pose_round_trip_keeps_a_normalised_quaternion():
    matrix = make_pose(rot_z(0.7) @ rot_x(-0.3), [0.01, -0.02, -0.1])
    pose = conversions.matrix_to_pose(matrix)
    q = pose.orientation
    assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, abs_tol=1e-12)
    np.testing.assert_allclose(conversions.pose_to_matrix(pose), matrix, atol=1e-12)


def test_transform_with_nan_or_zero_quaternion_is_rejected_by_reason():
    transform = Transform()
    transform.rotation.w = 1.0
    transform.translation.x = float("nan")
    with pytest.raises(conversions.InvalidInput) as error:
        conversions.transform_to_matrix(transform)
    assert error.value.reason == "bad_transform"
    transform.translation.x, transform.rotation.w = 0.0, 0.0
    with pytest.raises(conversions.InvalidInput):
        conversions.transform_to_matrix(transform)


def test_image_checks_encoding_size_and_padding():
    array = (np.arange(6 * 5) % 256).astype(np.uint8).reshape(6, 5)
    message = conversions.array_to_image(array, "us_image", None)
    np.testing.assert_array_equal(conversions.image_to_array(message, 6, 5), array)
    padded = Image(height=6, width=5, encoding="mono8", step=8, data=bytes(range(48)))
    assert conversions.image_to_array(padded, 6, 5).shape == (6, 5)
    for broken, reason in ((Image(height=6, width=5, encoding="rgb8", step=15, data=bytes(90)), "bad_encoding"),
                           (Image(height=6, width=5, encoding="mono8", step=5, data=b""), "empty_image"),
                           (Image(height=4, width=5, encoding="mono8", step=5, data=bytes(20)), "bad_size"),
                           (Image(height=6, width=5, encoding="mono8", step=5, data=bytes(10)), "bad_size")):
        with pytest.raises(conversions.InvalidInput) as error:
            conversions.image_to_array(broken, 6, 5)
        assert error.value.reason == reason


def test_cloud_round_trip():
    points = np.random.default_rng(0).normal(size=(50, 3))
    cloud = conversions.points_to_cloud(points, "map", None)
    assert cloud.width == 50 and cloud.point_step == 12
    np.testing.assert_allclose(conversions.cloud_to_points(cloud), points, atol=1e-6)


def test_scan_path_round_trip():
    poses = np.array([make_pose(rot_x(a), [0.0, 0.001 * i, -0.1]) for i, a in enumerate((-0.1, 0.0, 0.1))])
    path = ScanPath(id=7, kind=PathKind.FAN, poses=poses, anchor=poses[1], expected_gain=42.0,
                    description="fan sweep")
    message = conversions.scan_path_to_msg(path, "map", None)
    assert message.kind == message.FAN == 2 and message.header.frame_id == "map"
    back = conversions.msg_to_scan_path(message)
    assert back.id == 7 and back.kind == PathKind.FAN and back.description == "fan sweep"
    np.testing.assert_allclose(back.poses, poses, atol=1e-12)


def test_diagnostics_carry_the_counters_and_the_address():
    from diagnostic_msgs.msg import DiagnosticStatus

    array = conversions.diagnostics("tcp_stream: 127.0.0.1:5000", DiagnosticStatus.WARN, "0 sender(s) connected",
                                    {"frames_published": 3, "dropped_truncated": 2}, None)
    status = array.status[0]
    assert status.hardware_id == "127.0.0.1:5000" and status.level == DiagnosticStatus.WARN
    assert [(v.key, v.value) for v in status.values] == [("frames_published", "3"), ("dropped_truncated", "2")]


def test_the_status_message_names_the_core_phases_and_the_node_counts_every_drop_reason():
    from freehand_us_guide.msg import GuideStatus
    from freehand_us_guide.ros.calculation_node import DROP_REASONS
    from freehand_us_guide.session import Phase

    assert [getattr(GuideStatus, phase.name) for phase in Phase] == [phase.value for phase in Phase]
    assert len(DROP_REASONS) == 15 and len(set(DROP_REASONS)) == 15
    assert "tf_gap" in DROP_REASONS and "INITIAL" not in DROP_REASONS
