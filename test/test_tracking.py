"""TrackedTransforms: every refused transform has a reason; no pose across a tracking gap."""
import math

import numpy as np
import pytest
import rospy
from geometry_msgs.msg import TransformStamped

from freehand_us_guide.ros.conversions import InvalidInput
from freehand_us_guide.ros.tracking import TrackedTransforms

NOW = 1000.0


def transform(stamp, parent="map", child="camera_link", x=0.0, q=(0.0, 0.0, 0.0, 1.0)):
    message = TransformStamped()
    message.header.stamp = rospy.Time.from_sec(stamp)
    message.header.frame_id, message.child_frame_id = parent, child
    message.transform.translation.x = x
    (message.transform.rotation.x, message.transform.rotation.y,
     message.transform.rotation.z, message.transform.rotation.w) = q
    return message


@pytest.fixture
def tracking():
    tracked = TrackedTransforms(cache_time=10.0, max_future=0.5, max_gap=0.5,
                                clock=lambda: rospy.Time.from_sec(NOW))
    tracked.add(transform(0.0, "camera_link", "probe"), static=True)
    return tracked


def reason(tracking, message, static=False):
    with pytest.raises(InvalidInput) as error:
        tracking.add(message, static)
    return error.value.reason


def test_bad_transforms_have_reasons(tracking):
    assert reason(tracking, transform(NOW, parent="")) == "bad_transform"
    assert reason(tracking, transform(NOW, parent="/camera_link", child="camera_link")) == "bad_transform"
    assert reason(tracking, transform(NOW, q=(0.0, 0.0, 0.0, 0.0))) == "bad_transform"
    assert reason(tracking, transform(NOW, q=(0.0, 0.0, 0.0, 1.5))) == "bad_transform"
    assert reason(tracking, transform(NOW, x=math.nan)) == "bad_transform"
    assert reason(tracking, transform(0.0)) == "bad_stamp"
    assert reason(tracking, transform(NOW + 0.6)) == "future_stamp"
    tracking.add(transform(NOW), static=False)
    assert reason(tracking, transform(NOW - 10.5)) == "stale_transform"


def test_slightly_denormalised_quaternion_is_normalised(tracking):
    half = math.sqrt(0.5) * (1.0 + 5e-4)
    tracking.add(transform(NOW - 0.4, q=(0.0, 0.0, half, half)), static=False)
    tracking.add(transform(NOW, q=(0.0, 0.0, half, half)), static=False)
    pose = tracking.lookup("map", "probe", rospy.Time.from_sec(NOW - 0.2))
    assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)


def test_no_pose_across_a_gap_longer_than_max_gap(tracking):
    for t in np.arange(NOW - 5.0, NOW - 3.0 + 1e-9, 0.02):     # 50 Hz, then 3 s without a sample
        tracking.add(transform(float(t), x=0.01 * (t - NOW)), static=False)
    tracking.add(transform(NOW), static=False)
    inside = tracking.lookup("map", "probe", rospy.Time.from_sec(NOW - 4.01))
    assert inside[0, 3] == pytest.approx(0.01 * -4.01, abs=1e-9)
    with pytest.raises(InvalidInput) as error:
        tracking.lookup("map", "probe", rospy.Time.from_sec(NOW - 1.5))
    assert error.value.reason == "tf_gap"
    assert tracking.gap_at("map", "probe", NOW - 1.5) == pytest.approx(3.0, abs=1e-6)
    assert tracking.gap_at("map", "probe", NOW) == 0.0          # on a sample


def test_samples_out_of_order_within_the_cache_are_kept(tracking):
    tracking.add(transform(NOW - 1.0), static=False)
    tracking.add(transform(NOW), static=False)
    tracking.add(transform(NOW - 0.5, x=1.0), static=False)     # late but within the cache
    assert tracking.gap_at("map", "probe", NOW - 0.75) == pytest.approx(0.5)
    assert tracking.lookup("map", "probe", rospy.Time.from_sec(NOW - 0.5))[0, 3] == pytest.approx(1.0)


def test_the_probe_chain_cannot_be_re_parented():
    chain = {"camera_link": ("map", False), "probe": ("camera_link", True)}
    tracking = TrackedTransforms(cache_time=10.0, max_future=0.5, max_gap=0.5,
                                 clock=lambda: rospy.Time.from_sec(NOW), chain=chain)
    tracking.add(transform(0.0, "camera_link", "probe"), static=True)
    assert reason(tracking, transform(NOW, "map", "probe")) == "bad_frame"              # a second parent
    assert reason(tracking, transform(0.0, "map", "camera_link"), static=True) == "bad_frame"   # made static
    assert reason(tracking, transform(NOW, "odom", "camera_link")) == "bad_frame"
    tracking.add(transform(NOW, "map", "camera_link"), static=False)
    tracking.add(transform(NOW, "map", "elsewhere"), static=False)                       # other frames: free


def test_repeated_samples_and_endless_frame_names_are_bounded(tracking, monkeypatch):
    for t in (NOW - 0.3, NOW - 0.2, NOW - 0.1):
        tracking.add(transform(t), static=False)
    tracking.add(transform(NOW - 0.2), static=False)            # a repeat of an older sample: no duplicate
    assert list(tracking.samples["camera_link"]) == pytest.approx([NOW - 0.3, NOW - 0.2, NOW - 0.1])
    monkeypatch.setattr("freehand_us_guide.ros.tracking.MAX_FRAMES", 5)
    for i in range(3):
        tracking.add(transform(NOW, "map", f"frame_{i}"), static=False)
    assert reason(tracking, transform(NOW, "map", "frame_3")) == "bad_frame"
    tracking.add(transform(NOW, "map", "frame_0"), static=False)     # a known one still passes
