"""The session recording's parts as calculation_node reads them after a restart (ros/bag_io.py)."""
import os

import pytest

rosbag = pytest.importorskip("rosbag")
from sensor_msgs.msg import Image  # noqa: E402
import rospy  # noqa: E402

from freehand_us_guide.ros import bag_io  # noqa: E402


def write_part(path: str, stamps: list[float]) -> None:
    with rosbag.Bag(path, "w") as bag:
        for t in stamps:
            message = Image(height=1, width=1, encoding="mono8", step=1, data=b"\x00")
            message.header.stamp = rospy.Time.from_sec(t)
            bag.write("/us/image", message, t=rospy.Time.from_sec(t))


def image_stamps(folder: str) -> list[float]:
    return [m.header.stamp.to_sec() for kind, m in bag_io.recorded_inputs(folder, "/us/image", 0.0)
            if kind == "image"]


def test_a_part_closed_between_listing_and_reading_is_read_closed(tmp_path, monkeypatch):
    """rosbag record renames inputs_N.bag.active to inputs_N.bag when it splits; a reader that
    listed the .active name just before must read the closed part, not lose it (a CI run of the
    durability rostest met this race while copying the folder)."""
    write_part(str(tmp_path / "inputs_0.bag"), [1.0, 2.0])
    write_part(str(tmp_path / "inputs_1.bag"), [3.0, 4.0])
    listed = [str(tmp_path / "inputs_0.bag"), str(tmp_path / "inputs_1.bag.active")]   # as before the rename
    monkeypatch.setattr(bag_io.glob, "glob", lambda pattern: [p for p in listed if p.endswith(pattern[-4:])])
    assert image_stamps(str(tmp_path)) == [1.0, 2.0, 3.0, 4.0]


def test_an_open_part_is_read_through_a_reindexed_copy(tmp_path):
    write_part(str(tmp_path / "inputs_0.bag"), [1.0, 2.0])
    write_part(str(tmp_path / "inputs_1.bag"), [3.0])
    os.rename(tmp_path / "inputs_1.bag", tmp_path / "inputs_1.bag.active")
    assert image_stamps(str(tmp_path)) == [1.0, 2.0, 3.0]
    assert sorted(os.listdir(tmp_path)) == ["inputs_0.bag", "inputs_1.bag.active"]   # the original stays as it is
