"""A recorded session bag for ``reconstruct``: the probe pose at each image's stamp from the bag's
/tf and /tf_static, and the mono8 images in chunks. Message conversions are those of
``ros/conversions.py``; errors are ``BagImageError`` with a message fit for one line.
"""
from __future__ import annotations

import contextlib
import glob
import os
import shutil
import tempfile
from typing import Iterator

import numpy as np

from .bag_images import BagImageError, image_topic_count, open_bag

TF_TOPICS = ("/tf", "/tf_static")
TF_LEAD = 2.0     # s of tracking read before the first image to recover, for its interpolation


def _conversions():
    try:
        from . import conversions
    except ImportError as error:
        raise BagImageError(f"--bag needs the package's generated messages (source the workspace's "
                            f"setup.bash): {error}") from None
    return conversions


@contextlib.contextmanager
def session_bag(path: str):
    """The bag open for reading (see :func:`open_bag`); rosbag and deserialisation errors raised
    while it is read (a damaged chunk or message) come out as BagImageError."""
    bag = open_bag(path)   # first: it reports a missing rosbag module in one line
    import genpy
    import rosbag

    with bag:
        try:
            yield bag
        except (rosbag.ROSBagException, genpy.DeserializationError) as error:
            raise BagImageError(f"{path}: damaged bag ({type(error).__name__}: {error}); try "
                                f"'rosbag reindex {path}' or 'rosbag check {path}'") from None


def check_session_bag(bag, path: str, image_topic: str) -> int:
    """Number of images on ``image_topic``; BagImageError when the topic is absent, not
    sensor_msgs/Image, empty, or the bag has no /tf."""
    count = image_topic_count(bag, path, image_topic)
    if not any(topic in bag.get_type_and_topic_info().topics for topic in TF_TOPICS):
        raise BagImageError(f"{path}: no /tf or /tf_static, so no probe pose (record with record:=true)")
    if count == 0:
        raise BagImageError(f"{path}: no message on {image_topic}")
    return count


def read_bag_poses(bag, image_topic: str, reference_frame: str, probe_frame: str) -> np.ndarray:
    """The reference → probe pose at the stamp of each image on ``image_topic`` (n × 4 × 4,
    metres; NaN where tf cannot answer), from the bag's /tf and /tf_static. Transforms with NaN
    or a zero quaternion are left out, as the node drops them."""
    import rospy
    import tf2_ros

    conversions = _conversions()
    start, end = bag.get_start_time(), bag.get_end_time()
    buffer = tf2_ros.BufferCore(rospy.Duration(max(end - start, 0.0) + 10.0))
    for topic, message, _ in bag.read_messages(topics=list(TF_TOPICS)):
        for recorded in message.transforms:
            try:
                matrix = conversions.transform_to_matrix(recorded.transform)
            except conversions.InvalidInput:
                continue
            # A real TransformStamped (rosbag gives its own generated class, which tf2 refuses).
            transform = conversions.matrix_to_transform(matrix, recorded.header.frame_id,
                                                        recorded.child_frame_id, recorded.header.stamp)
            if topic == "/tf_static":
                buffer.set_transform_static(transform, "bag")
            else:
                buffer.set_transform(transform, "bag")
    poses = []
    for _, message, _ in bag.read_messages(topics=[image_topic]):
        try:
            found = buffer.lookup_transform_core(reference_frame, probe_frame, message.header.stamp)
            poses.append(conversions.transform_to_matrix(found.transform))
        except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException):
            poses.append(np.full((4, 4), np.nan))
    return np.array(poses).reshape(-1, 4, 4)


def iter_bag_images(bag, path: str, image_topic: str, rows: int, columns: int) -> Iterator[np.ndarray]:
    """The mono8 images on ``image_topic`` as (rows, columns) uint8 arrays, in bag order, one at a
    time; BagImageError for an image of another encoding or size."""
    conversions = _conversions()
    for index, (_, message, _) in enumerate(bag.read_messages(topics=[image_topic])):
        try:
            yield conversions.image_to_array(message, rows, columns)
        except conversions.InvalidInput as error:
            raise BagImageError(f"{path}: image {index} on {image_topic}: {error} "
                                "(reconstruct needs mono8 images of the probe config's size)") from None


def _readable_parts(folder: str, scratch: str) -> list[str]:
    """The session recording's parts in time order; an open part (``.bag.active``: rosbag record is
    still writing it, or died) is read through a reindexed copy in ``scratch``."""
    import rosbag

    parts = []
    names = glob.glob(os.path.join(folder, "inputs_*.bag")) + glob.glob(os.path.join(folder, "inputs_*.bag.active"))
    for path in sorted(names):
        if path.endswith(".active"):
            copy = os.path.join(scratch, os.path.basename(path)[: -len(".active")])
            try:
                shutil.copyfile(path, copy)
            except FileNotFoundError:       # rosbag closed it since the glob: it is a .bag now
                closed = path[: -len(".active")]
                if os.path.exists(closed) and closed not in names:
                    parts.append(closed)
                continue
            try:
                with rosbag.Bag(copy, "a", allow_unindexed=True) as bag:
                    for _ in bag.reindex():
                        pass
            except (rosbag.ROSBagException, OSError, ValueError):
                continue            # too little written yet to hold one chunk
            path = copy
        parts.append(path)
    return parts


def recorded_inputs(folder: str, image_topic: str, since: float) -> Iterator[tuple[str, object]]:
    """What session_recorder recorded in ``folder``, as the node's own message classes: first
    ("tf_static", TFMessage) all of it and ("tf", TFMessage) from bag time ``since`` − TF_LEAD,
    then ("image", Image) from ``since`` on, in recording order. A damaged part ends that part only."""
    import genpy
    import rosbag
    import rospy
    from sensor_msgs.msg import Image
    from tf2_msgs.msg import TFMessage

    with tempfile.TemporaryDirectory(prefix="freehand_us_guide_recovery_") as scratch:
        parts = _readable_parts(folder, scratch)
        for topic, kind, start in (("/tf_static", TFMessage, 0.0), ("/tf", TFMessage, since - TF_LEAD),
                                   (image_topic, Image, since)):
            for path in parts:
                try:
                    with rosbag.Bag(path) as bag:
                        for _, raw, _ in bag.read_messages(topics=[topic], raw=True,
                                                           start_time=rospy.Time.from_sec(max(start, 0.0))):
                            message = kind()
                            message.deserialize(raw[1])
                            yield ("image" if kind is Image else topic.lstrip("/")), message
                except (rosbag.ROSBagException, genpy.DeserializationError, OSError):
                    continue


__all__ = ["BagImageError", "check_session_bag", "iter_bag_images", "open_bag", "read_bag_poses", "recorded_inputs",
           "session_bag"]
