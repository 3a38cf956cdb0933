"""The tracker's transforms as the calculation node takes them: checked before tf2 sees them, so
every rejected transform is counted by reason, and looked up only where the tracker measured.

tf2 itself rejects a self-transform, an empty frame id, NaN or a denormalised quaternion with a
log line and nothing to count; it lets a transform stamped an hour ahead push every real one out
as TF_OLD_DATA, and it interpolates across a tracking outage of any length.
"""
from __future__ import annotations

import bisect
import collections

import numpy as np
import rospy
import tf2_ros
from geometry_msgs.msg import TransformStamped

from freehand_us_guide.msg import GuideStatus

from .conversions import QUATERNION_TOLERANCE, InvalidInput, transform_to_matrix

MAX_FRAMES = 1000        # tracked frames kept; a stream of new frame names must not grow without end


class TrackedTransforms:
    """A tf2 buffer fed through checks, with each dynamic frame's sample times kept for gaps."""

    def __init__(self, cache_time: float, max_future: float, max_gap: float, clock=rospy.Time.now,
                 chain: dict[str, tuple[str, bool]] | None = None):
        self.buffer = tf2_ros.Buffer(cache_time=rospy.Duration(cache_time), debug=False)
        self.cache_time = cache_time
        self.max_future = max_future
        self.max_gap = max_gap
        self.clock = clock
        self.chain = dict(chain or {})       # child → (parent, static) the lookups rely on
        self.parent: dict[str, str] = {}
        self.static: set[str] = set()
        self.samples: dict[str, collections.deque] = collections.defaultdict(collections.deque)

    def add(self, transform: TransformStamped, static: bool) -> None:
        """Into the buffer, or InvalidInput with the reason it was refused."""
        parent = transform.header.frame_id.lstrip("/")
        child = transform.child_frame_id.lstrip("/")
        if not parent or not child:
            raise InvalidInput(GuideStatus.BAD_TRANSFORM, f"empty frame id ('{parent}' → '{child}')")
        if parent == child:
            raise InvalidInput(GuideStatus.BAD_TRANSFORM, f"'{child}' transformed to itself")
        if child in self.chain and self.chain[child] != (parent, static):
            want, fixed = self.chain[child]
            raise InvalidInput(GuideStatus.BAD_FRAME, f"{'static ' if static else ''}{parent} → {child}: "
                               f"'{child}' is {'a static' if fixed else 'a tracked'} child of '{want}'")
        if child not in self.parent and len(self.parent) >= MAX_FRAMES:
            raise InvalidInput(GuideStatus.BAD_FRAME, f"{parent} → {child}: more than {MAX_FRAMES} frames")
        transform_to_matrix(transform.transform)          # NaN, Inf, zero quaternion
        q = transform.transform.rotation
        norm = float(np.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise InvalidInput(GuideStatus.BAD_TRANSFORM, f"{parent} → {child}: quaternion norm {norm:.6g}, not 1")
        q.x, q.y, q.z, q.w = q.x / norm, q.y / norm, q.z / norm, q.w / norm
        if static:
            self.parent[child] = parent
            self.static.add(child)
            self.buffer.set_transform_static(transform, "tracker")
            return
        if transform.header.stamp.is_zero():
            raise InvalidInput(GuideStatus.BAD_STAMP, f"{parent} → {child} stamped 0 (only /tf_static may be)")
        stamp = transform.header.stamp.to_sec()
        now = self.clock().to_sec()
        if stamp > now + self.max_future:
            raise InvalidInput(GuideStatus.FUTURE_STAMP, f"{parent} → {child} stamped {stamp - now:.3f} s ahead")
        samples = self.samples[child]
        if samples and stamp < samples[-1] - self.cache_time:
            raise InvalidInput(GuideStatus.STALE_TRANSFORM,
                               f"{parent} → {child} stamped {samples[-1] - stamp:.3f} s before its latest sample")
        if samples and stamp <= samples[-1]:
            index = bisect.bisect_left(samples, stamp)
            if samples[index] == stamp:
                return                                    # a repeat: tf2 would warn TF_REPEATED_DATA
            samples.insert(index, stamp)
        else:
            samples.append(stamp)
        while samples and samples[0] < samples[-1] - self.cache_time:
            samples.popleft()
        self.parent[child] = parent
        self.buffer.set_transform(transform, "tracker")

    def gap_at(self, target: str, source: str, when: float) -> float:
        """Longest interval between the tracker samples around ``when`` of the dynamic frames on the
        way from ``source`` up to ``target`` (0 where a sample falls on ``when``)."""
        gap, frame, seen = 0.0, source, set()
        while frame != target and frame in self.parent and frame not in seen:
            seen.add(frame)
            if frame not in self.static and self.samples.get(frame):
                samples = self.samples[frame]
                index = bisect.bisect_left(samples, when)
                if index < len(samples) and abs(samples[index] - when) < 1e-6:
                    pass
                elif 0 < index < len(samples):
                    gap = max(gap, samples[index] - samples[index - 1])
            frame = self.parent[frame]
        return gap

    def lookup(self, target: str, source: str, when: rospy.Time) -> np.ndarray:
        """4×4 pose of ``source`` in ``target`` at ``when``; tf2's exceptions pass through;
        InvalidInput ``tf_gap`` when the tracker measured nothing for longer than max_gap there."""
        transform = self.buffer.lookup_transform(target, source, when)
        gap = self.gap_at(target, source, when.to_sec())
        if gap > self.max_gap:
            raise InvalidInput(GuideStatus.TF_GAP, f"no tracker sample for {gap:.3f} s around {when.to_sec():.3f} "
                               f"(node/max_tf_gap {self.max_gap} s)")
        return transform_to_matrix(transform.transform)

    def latest(self, target: str, source: str) -> np.ndarray:
        return transform_to_matrix(self.buffer.lookup_transform(target, source, rospy.Time(0)).transform)
