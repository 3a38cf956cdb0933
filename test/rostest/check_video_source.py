#!/usr/bin/python3
"""rostest driver: video_source on a video file written by cv2.VideoWriter from PLUS's
frame-grabber recording (USTC_FrameGrabber_ProbeTranslationData.igs.mha): every frame is
published, exactly the crop of its source frame, and the crop removes the on-screen text."""
import os
import pathlib
import time
import unittest

import cv2
import numpy as np
import rospy
import rostest
from sensor_msgs.msg import Image

from freehand_us_guide.io.plus import read_plus_sequence

from spine_common import PLUS_DATA

TEXT_LEVEL = 60     # on-screen text is bright and the same in every frame; the echoes move


def static_bright(frames):
    return np.asarray(frames).min(axis=0) > TEXT_LEVEL


class VideoSourceTest(unittest.TestCase):
    def test_crop_removes_the_on_screen_text(self):
        frames = read_plus_sequence(PLUS_DATA / "USTC_FrameGrabber_ProbeTranslationData.igs.mha").images
        path = pathlib.Path(rospy.get_param("~video"))
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name("partial_" + path.name)
        writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"FFV1"), 10.0,
                                 (frames.shape[2], frames.shape[1]), isColor=True)
        self.assertTrue(writer.isOpened(), "cv2.VideoWriter cannot write FFV1")
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
        writer.release()
        received = []
        rospy.Subscriber("/us/image", Image, received.append, queue_size=500, buff_size=2 ** 26)
        time.sleep(1.0)
        os.replace(partial, path)                  # video_source opens it once it is whole
        deadline = time.monotonic() + 60.0
        while len(received) < len(frames) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        path.unlink()
        x, y, width, height = rospy.get_param("~crop")
        self.assertEqual(len(received), len(frames), "frames lost")
        images = np.array([np.frombuffer(m.data, np.uint8).reshape(m.height, m.width) for m in received])
        self.assertEqual(images.shape[1:], (height, width))
        self.assertEqual(received[0].encoding, "mono8")
        crops = frames[:, y:y + height, x:x + width]
        self.assertEqual(int(np.abs(images.astype(int) - crops).max()), 0, "not the crop of the source frames")
        text_full, text_cropped = int(static_bright(frames).sum()), int(static_bright(images).sum())
        print(f"{len(received)} frames of {width}×{height}; static bright (on-screen text) pixels: {text_full} in the "
              f"{frames.shape[2]}×{frames.shape[1]} screen, {text_cropped} in the crop; probe/image "
              f"{rospy.get_param('/probe/image/rows')}×{rospy.get_param('/probe/image/columns')}")
        self.assertGreater(text_full, 2000, "the recording should show its on-screen text")
        self.assertLess(text_cropped, 0.01 * text_full)
        self.assertEqual((rospy.get_param("/probe/image/rows"), rospy.get_param("/probe/image/columns")),
                         (height, width))


if __name__ == "__main__":
    rospy.init_node("check_video_source")
    rostest.rosrun("freehand_us_guide", "video_source_check", VideoSourceTest)
