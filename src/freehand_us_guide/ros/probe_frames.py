"""probe_frames: the static frames of the probe assembly, from config/probe.yaml.

camera_link → probe is the 3D-printed mount (thesis eq. 4.1–4.2); probe → us_image places the
image's top centre at the transducer face, columns along probe x, rows along −probe z.
"""
from __future__ import annotations

import numpy as np
import rospy
import tf2_ros

from ..geometry import PROBE_TO_IMAGE_ROTATION, make_pose
from .conversions import matrix_to_transform
from .params import read_probe_setup


def main() -> None:
    rospy.init_node("probe_frames")
    setup = read_probe_setup()
    frames, stamp = setup.frames, rospy.Time.now()
    broadcaster = tf2_ros.StaticTransformBroadcaster()
    broadcaster.sendTransform([
        matrix_to_transform(setup.camera_to_probe.matrix(), frames.camera, frames.probe, stamp),
        matrix_to_transform(make_pose(PROBE_TO_IMAGE_ROTATION, np.zeros(3)), frames.probe, frames.image, stamp),
    ])
    rospy.spin()
