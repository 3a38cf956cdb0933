"""sensor_msgs/Image frames from a rosbag, as uint8 grey arrays (for the ``analyze`` tool).

mono8 (and 8UC1) frames are used as they are, rgb8/bgr8 (and their alpha variants) are
converted to grey; 16-bit and other encodings are refused. Every frame must have the size of
the first. Errors are ``BagImageError`` with a message fit for one line.
"""
from __future__ import annotations

import numpy as np

IMAGE_TYPE = "sensor_msgs/Image"


class BagImageError(ValueError):
    """The bag cannot be read, has no such image topic, or holds frames analyze cannot use."""


def open_bag(path: str):
    """``rosbag.Bag(path)`` for reading; BagImageError (one line) when rosbag is missing, the file
    is absent or not a bag, or the bag has no index (with the ``rosbag reindex`` hint)."""
    try:
        import rosbag
    except ImportError as error:
        raise BagImageError(f"--bag needs the ROS 'rosbag' Python package (Debian: python3-rosbag): "
                            f"{error}") from None
    try:
        return rosbag.Bag(path)
    except rosbag.ROSBagUnindexedException:
        raise BagImageError(f"{path}: the bag has no index (recording cut short?); repair it with "
                            f"'rosbag reindex {path}'") from None
    except (rosbag.ROSBagException, OSError, ValueError) as error:
        raise BagImageError(f"{path}: not a readable rosbag: {error}") from None


def count_images(path: str, topic: str) -> int:
    """Number of messages on ``topic``; BagImageError when the bag is unreadable or the topic is
    absent or not sensor_msgs/Image."""
    with open_bag(path) as bag:
        return image_topic_count(bag, path, topic)


def image_topic_count(bag, path: str, topic: str) -> int:
    """:func:`count_images` on a bag already open."""
    topics = bag.get_type_and_topic_info().topics
    if topic not in topics:
        images = sorted(name for name, info in topics.items() if info.msg_type == IMAGE_TYPE)
        raise BagImageError(f"{path}: no topic {topic}; image topics in the bag: "
                            f"{', '.join(images) or 'none'}")
    if topics[topic].msg_type != IMAGE_TYPE:
        raise BagImageError(f"{path}: {topic} is {topics[topic].msg_type}, not {IMAGE_TYPE}")
    return int(topics[topic].message_count)


def check_first_image(path: str, topic: str) -> tuple[int, int]:
    """(rows, columns) of the first frame on ``topic``, after checking its encoding."""
    with open_bag(path) as bag:
        for _, message, _ in bag.read_messages(topics=[topic]):
            return _array(message, path, 0).shape
    raise BagImageError(f"{path}: no message on {topic}")


def _array(message, path: str, index: int, shape: tuple | None = None) -> np.ndarray:
    from .conversions import InvalidInput, image_to_array

    try:
        rows, columns = shape if shape is not None else (None, None)
        return image_to_array(message, rows, columns, grey=True)
    except InvalidInput as error:
        raise BagImageError(f"{path}: image {index}: {error}") from None


def read_bag_images(path: str, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Frames (n, rows, columns) uint8 and their header stamps (s) of every image on ``topic``."""
    frames, stamps = [], []
    with open_bag(path) as bag:
        for index, (_, message, _) in enumerate(bag.read_messages(topics=[topic])):
            shape = frames[0].shape if frames else None
            frames.append(np.array(_array(message, path, index, shape), dtype=np.uint8))
            stamps.append(message.header.stamp.to_sec())
    if not frames:
        raise BagImageError(f"{path}: no message on {topic}")
    return np.stack(frames), np.array(stamps)
