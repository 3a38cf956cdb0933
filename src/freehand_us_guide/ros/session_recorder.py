"""session_recorder: records the session's inputs into its folder with ``rosbag record``, so that
images that arrive while calculation_node is down are not lost: after a restart the node
registers them from this recording (docs/durability.md).

The recording is split every ``~split_duration`` s: a crash leaves at most that much in the one
``.bag.active`` part, which the node reads through a reindexed copy.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time

import rospy

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """The recorder's child gets SIGINT (and closes its bag) when this node dies, even by kill -9."""
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGINT)


def main() -> None:
    rospy.init_node("session_recorder")
    folder = os.path.expanduser(str(rospy.get_param("~session_dir", "")))
    topics = rospy.get_param("~topics", [])
    split = rospy.get_param("~split_duration", 60)
    if not folder or not isinstance(topics, list) or not topics or not all(isinstance(t, str) for t in topics):
        rospy.logfatal("session_recorder: parameters '~session_dir' (a folder) and '~topics' (a list of "
                       f"topic names) are required; got {folder!r} and {topics!r}")
        raise SystemExit(2)
    if isinstance(split, bool) or not isinstance(split, (int, float)) or not 1 <= split <= 3600:
        rospy.logfatal(f"session_recorder: parameter '~split_duration' = {split!r} must be 1 … 3600 s")
        raise SystemExit(2)
    os.makedirs(folder, exist_ok=True)
    # Chunks of 64 KB close after every image: a reader of the open part (a restarted
    # calculation_node) then misses at most the message being written, not a 768 KB chunk.
    command = ["rosbag", "record", "--split", f"--duration={int(split)}", "--chunksize=64",
               "-o", os.path.join(folder, "inputs"),
               f"__name:={rospy.get_name().rsplit('/', 1)[-1]}_rosbag", f"__ns:={rospy.get_namespace()}", *topics]
    recorder = subprocess.Popen(command, preexec_fn=_die_with_parent)
    rospy.loginfo(f"session_recorder: recording {' '.join(topics)} into {folder}")
    rospy.on_shutdown(lambda: recorder.poll() is None and recorder.send_signal(signal.SIGINT))
    while not rospy.is_shutdown() and recorder.poll() is None:
        time.sleep(0.2)
    if recorder.poll() is None:
        try:
            recorder.wait(timeout=10.0)      # rosbag closes the bag (renames .active) on SIGINT
        except subprocess.TimeoutExpired:
            recorder.kill()
    elif not rospy.is_shutdown():
        rospy.logerr(f"session_recorder: rosbag record ended with code {recorder.returncode}")
        raise SystemExit(1)
