#!/usr/bin/python3
"""rostest driver (test/fuzz.test): hostile messages mixed with valid ones on every ROS input of
calculation_node, operator_node and simulation_node (≥ 10,000 in all; the count is asserted).

calculation_node (/us/image, /tf, /tf_static, /guide/confirm_path and RViz's path-done button on
/guide/path_done/feedback): each bad input is sent with
the reason it must be counted under (the order of the node's checks decides it: see
_on_image, _check_image, tracking.TrackedTransforms.add and conversions.image_to_array), and
the counters must match exactly where the reason is deterministic; every valid image (textured
tissue at an upright probe pose over the region, stamped at a tracker sample; some with rows
padded to a longer step, some with data past height·step, which the node ignores as cv_bridge
does) must register;
a transform or image stamped 100 s or 1 h ahead must not hold registration up for longer than
node/tf_timeout; images stamped inside a tracking outage longer than node/max_tf_gap are tf_gap;
the node's RSS stays bounded while 4000×4000 images flood in behind an image that waits for
its pose; a burst of 50 confirms of the current path completes exactly one path.

operator_node (guide/scan_path, remapped): paths with NaN/Inf or zero quaternions, unknown kinds,
no poses or 50,000 of them never reach the simulated hand: it keeps publishing finite tf at its
rate, never confirms such a path, and follows and confirms the valid ones.

simulation_node (/tf, /tf_static, remapped): NaN, denormalised, self, empty, stale, wrong-parent,
huge and future transforms; it keeps rendering the valid poses, and a pose stamped ahead of the
clock does not stop it. Future poses come one at a time: a stream of them faster than its 20 Hz
timer still holds it up (its tf2 buffer takes whatever the listener gives it; calculation_node
checks transforms before tf2, simulation_node does not).

Everything is paced by what the nodes report (status counters, published frames), never by
fixed sleeps, so that no rospy queue drops a message the counts rely on.
"""
import collections
import json
import math
import threading
import time
import unittest
import xmlrpc.client

import numpy as np
import rosgraph
import rosnode
import rospy
import rostest
from geometry_msgs.msg import Point, Pose, Quaternion, TransformStamped
from sensor_msgs.msg import Image
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import InteractiveMarkerFeedback

from freehand_us_guide.geometry import invert_pose, quaternion_from_matrix, upright_probe_pose
from freehand_us_guide.msg import GuideStatus, ScanPath as ScanPathMsg
from freehand_us_guide.probe import ProbeSetup
from freehand_us_guide.srv import ConfirmPath, ConfirmPathResponse

NS = 1_000_000_000
US = 1_000
ROUNDS = 70                 # calculation_node fuzz rounds
SAMPLES_PER_ROUND = 6       # tracker samples a round's valid (and no_contact) images sit on
HOSTILE_TF_PER_ROUND = 100
HOSTILE_IMAGES_PER_ROUND = 34
TF_CHUNK = 120              # messages between two waits: the node's /tf queue holds 200
IMAGE_CHUNK = 40            # its image queue holds 50
OPERATOR_HOSTILE = 600
SIM_HOSTILE = 2000
MIN_HOSTILE = 10_000
LATENCY_MARGIN = 0.5        # s on top of node/tf_timeout for registration after a future stamp
# Bytes in flight besides the queue: rospy's recv chunk, read buffer, its slice and the deserialised
# message of a 16 MB frame, and the frame being checked (measured +60 to +115 MB in all).
RSS_ALLOWANCE = 160 * 2 ** 20
TF_CACHE = 120.0            # calculation_node's tf cache (stale_transform beyond it)
QUATERNION_TOLERANCE = 1e-3
FRAMES = ("map", "camera_link", "probe", "us_image")


def stamp(ns):
    return rospy.Time(int(ns) // NS, int(ns) % NS)


def now_ns():
    return (rospy.Time.now().to_nsec() // US) * US     # whole µs: the node compares float seconds


def raw_transform(parent, child, ns, translation=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0, 1.0)):
    message = TransformStamped()
    message.header.stamp, message.header.frame_id, message.child_frame_id = stamp(ns), parent, child
    t, q = message.transform.translation, message.transform.rotation
    t.x, t.y, t.z = map(float, translation)
    q.x, q.y, q.z, q.w = map(float, rotation)
    return message


def matrix_transform(parent, child, ns, matrix, scale=1.0):
    """``matrix`` as a transform; ``scale`` multiplies the quaternion (denormalised on purpose)."""
    return raw_transform(parent, child, ns, matrix[:3, 3], scale * quaternion_from_matrix(matrix[:3, :3]))


def image(ns, data, rows, columns, step, encoding="mono8", frame="us_image"):
    message = Image()
    message.header.stamp, message.header.frame_id = stamp(ns), frame
    message.height, message.width, message.encoding, message.step = rows, columns, encoding, step
    message.data = data
    return message


def finite_unit(transform):
    t, q = transform.transform.translation, transform.transform.rotation
    values = [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
    return all(math.isfinite(v) for v in values) and abs(math.sqrt(sum(v * v for v in values[3:])) - 1) < 1e-3


class Ledger:
    """What calculation_node must have counted: exact counts by reason, plus a pool of inputs
    whose reason depends on timing (the flood: bad_size when checked, queue_full when evicted
    first, no_tf for the image they queue behind)."""

    POOL = ("bad_size", "queue_full", "no_tf")

    def __init__(self):
        self.expected = collections.Counter()
        self.pool = 0
        self.registered = 0
        self.hostile = collections.Counter()     # hostile messages by input, for the total and the report
        self.transforms = collections.Counter()  # hostile transforms (a TFMessage may hold several)

    def total(self):
        return sum(self.expected.values()) + self.pool


class Model:
    """The tracker samples calculation_node has accepted, per child frame (µs-whole ns), to know
    what each transform and each image between samples will get."""

    def __init__(self):
        self.samples = collections.defaultdict(list)

    def latest(self, child):
        samples = self.samples[child]
        return samples[-1] if samples else None

    def expect(self, transform, static, clock_ns, max_future):
        """The reason TrackedTransforms.add refuses ``transform`` with, or None (accepted, recorded)."""
        parent, child = transform.header.frame_id.lstrip("/"), transform.child_frame_id.lstrip("/")
        if not parent or not child or parent == child:
            return "bad_transform"
        t, q = transform.transform.translation, transform.transform.rotation
        values = np.array([t.x, t.y, t.z, q.x, q.y, q.z, q.w])
        if not np.all(np.isfinite(values)) or np.linalg.norm(values[3:]) < 1e-6:
            return "bad_transform"
        if abs(float(np.linalg.norm(values[3:])) - 1.0) > QUATERNION_TOLERANCE:
            return "bad_transform"
        if static:
            return None
        ns = transform.header.stamp.to_nsec()
        if ns == 0:
            return "bad_stamp"
        if ns > clock_ns + max_future * NS:
            return "future_stamp"
        latest = self.latest(child)
        if latest is not None and ns < latest - TF_CACHE * NS:
            return "stale_transform"
        samples = self.samples[child]
        if ns not in samples:
            samples.insert(int(np.searchsorted(samples, ns)), ns)
        return None

    def gap_at(self, child, ns):
        samples = self.samples[child]
        index = int(np.searchsorted(samples, ns))
        if index < len(samples) and samples[index] == ns:
            return 0.0
        if 0 < index < len(samples):
            return (samples[index] - samples[index - 1]) / NS
        return math.inf


class FuzzTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.started = time.monotonic()
        node = rospy.get_param("/calculation_node/node", {})
        cls.tf_timeout = float(node.get("tf_timeout", 0.3))
        cls.max_tf_gap = float(node.get("max_tf_gap", 0.5))
        cls.max_future = float(node.get("max_future", 0.5))
        cls.queue_bytes = int(node.get("queue_bytes", 256 * 2 ** 20))
        setup = ProbeSetup.from_mapping(rospy.get_param("/probe"))
        cls.rows, cls.columns = setup.image.rows, setup.image.columns
        cls.camera_from_probe = invert_pose(setup.camera_to_probe.matrix())
        cls.rng = np.random.default_rng(17)
        cls.ledger, cls.model = Ledger(), Model()
        cls.status = None
        cls.last_valid = 0               # stamp of the last valid image sent (all of them register)
        cls.report = {}
        rospy.Subscriber("/guide/status", GuideStatus, cls._on_status, queue_size=20)
        cls.tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=2000)
        cls.static_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=500)
        cls.image_pub = rospy.Publisher("/us/image", Image, queue_size=200)
        cls.button_pub = rospy.Publisher("/guide/path_done/feedback", InteractiveMarkerFeedback, queue_size=200)
        # Textured tissue: speckle around grey 30 with a brighter layer, as a B-mode frame of agar.
        cls.tissue = []
        for _ in range(6):
            frame = np.clip(cls.rng.rayleigh(24.0, (cls.rows, cls.columns)), 0, 255)
            band = int(cls.rng.integers(100, cls.rows - 100))
            frame[band:band + 12] *= 3.0
            cls.tissue.append(np.clip(frame, 0, 255).astype(np.uint8))

    @classmethod
    def tearDownClass(cls):
        cls.report["seconds"] = round(time.monotonic() - cls.started, 1)
        print("fuzz report: " + json.dumps(cls.report, sort_keys=True), flush=True)

    @classmethod
    def _on_status(cls, status):
        cls.status = status

    # --- helpers ------------------------------------------------------------------------------
    def wait_until(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not rospy.is_shutdown():
            if predicate():
                return
            time.sleep(0.01)
        self.fail(f"timed out after {timeout} s waiting for {what}")

    def wait_connections(self, publisher, count=1, timeout=30.0):
        self.wait_until(lambda: publisher.get_num_connections() >= count, timeout,
                        f"a subscriber on {publisher.resolved_name}")

    def drops(self, status=None):
        status = status or self.status
        return dict(zip(status.drop_reasons, status.drop_counts))

    def check_counts(self, what, status):
        """Each deterministic reason exactly; the flood's pool in sum."""
        drops, ledger = self.drops(status), self.ledger
        wrong = {reason: (drops.get(reason, 0), ledger.expected[reason])
                 for reason in set(drops) | set(ledger.expected)
                 if reason not in Ledger.POOL and drops.get(reason, 0) != ledger.expected[reason]}
        extra = {reason: drops.get(reason, 0) - ledger.expected[reason] for reason in Ledger.POOL}
        self.assertFalse(wrong, f"{what}: counted vs expected {wrong}; all counters {drops}")
        self.assertTrue(all(v >= 0 for v in extra.values()) and sum(extra.values()) == ledger.pool,
                        f"{what}: {extra} beyond the exact counts, the flood's pool is {ledger.pool}; {drops}")
        self.assertEqual(status.images_registered, ledger.registered, f"{what}: images registered")

    def settle(self, what, timeout=30.0):
        """Wait until the node has accounted for everything sent (counted or registered), then
        compare the counters reason by reason."""
        want_drops, want_registered = self.ledger.total(), self.ledger.registered
        deadline = time.monotonic() + timeout
        status = self.status
        while time.monotonic() < deadline and not rospy.is_shutdown():
            status = self.status
            if status is not None:
                dropped = sum(status.drop_counts)
                if (dropped, status.images_registered) == (want_drops, want_registered):
                    self.check_counts(what, status)
                    return status
                if dropped > want_drops or status.images_registered > want_registered:
                    break
            time.sleep(0.01)
        self.fail(f"{what}: the node accounted for {sum(status.drop_counts) if status else None} drops and "
                  f"{status.images_registered if status else None} registrations, expected {want_drops} and "
                  f"{want_registered}; counters {self.drops(status) if status else None}, "
                  f"expected {dict(self.ledger.expected)} + pool {self.ledger.pool}")

    def camera(self, ns, probe_pose, scale=1.0, parent="map"):
        return matrix_transform(parent, "camera_link", ns, probe_pose @ self.camera_from_probe, scale)

    def valid_probe_pose(self):
        x, y = self.rng.uniform(-0.04, 0.04, 2)
        return upright_probe_pose(float(x), float(y), -0.10, float(self.rng.uniform(-math.pi, math.pi)))

    def send_tf(self, items):
        """Publish (transform list, static) messages in order, in chunks the node's queues hold,
        each chunk waited for (the model predicts what each transform gets)."""
        chunk = 0
        for transforms, static in items:
            hostile = False
            for transform in transforms:
                reason = self.model.expect(transform, static, now_ns(), self.max_future)
                if reason is not None:
                    self.ledger.expected[reason] += 1
                    self.ledger.transforms[reason] += 1
                    hostile = True
            if hostile:
                self.ledger.hostile["tf_static" if static else "tf"] += 1
            (self.static_pub if static else self.tf_pub).publish(TFMessage(transforms=transforms))
            chunk += 1
            if chunk >= TF_CHUNK:
                self.settle("tf chunk")
                chunk = 0
        self.settle("tf")

    def send_images(self, items, what):
        """Publish (message, reason) in order; reason None: it must register."""
        for start in range(0, len(items), IMAGE_CHUNK):
            for message, reason in items[start:start + IMAGE_CHUNK]:
                if reason is None:
                    self.ledger.registered += 1
                    self.last_valid = max(self.last_valid, message.header.stamp.to_nsec())
                else:
                    self.ledger.expected[reason] += 1
                    self.ledger.hostile["image"] += 1
                self.image_pub.publish(message)
            self.settle(what)

    def tissue_image(self, ns, variant="plain"):
        array = self.tissue[int(self.rng.integers(len(self.tissue)))]
        rows, columns = array.shape
        if variant == "padded":           # rows padded to a longer step, as the message format allows
            padded = np.zeros((rows, columns + 6), np.uint8)
            padded[:, :columns] = array
            return image(ns, padded.tobytes(), rows, columns, columns + 6)
        data = array.tobytes()
        if variant == "longer":           # one byte past height·step: ignored, as cv_bridge does
            data += b"\x07"
        return image(ns, data, rows, columns, columns)

    # --- the hostile inputs -----------------------------------------------------------------------
    def hostile_transform(self, ns):
        """One transform calculation_node must refuse (or, the last kinds, accept harmlessly)."""
        rng, pose = self.rng, self.valid_probe_pose()
        kind = int(rng.integers(16))
        nan, inf = float("nan"), float("inf")
        if kind == 0:
            t = [0.0, 0.0, 0.1]
            t[int(rng.integers(3))] = nan
            return raw_transform("map", "camera_link", ns, t)
        if kind == 1:
            q = [0.0, 0.0, 0.0, 1.0]
            q[int(rng.integers(4))] = [nan, inf, -inf][int(rng.integers(3))]
            return raw_transform("map", "camera_link", ns, (0.0, 0.0, 0.1), q)
        if kind == 2:
            return raw_transform("map", "camera_link", ns, (inf, 0.0, -inf))
        if kind == 3:
            return raw_transform("map", "camera_link", ns, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 0.0))
        if kind == 4:                       # denormalised beyond tf2's tolerance
            return self.camera(ns, pose, scale=float(rng.choice([0.5, 2.0, 1.01, 0.98, 1e-3, 1e6])))
        if kind == 5:
            parent, child = [("", "camera_link"), ("map", ""), ("/", "camera_link"), ("map", "//"), ("", "")][
                int(rng.integers(5))]
            return raw_transform(parent, child, ns)
        if kind == 6:
            parent, child = [("camera_link", "camera_link"), ("/map", "map"), ("probe", "/probe"),
                             ("fuzz", "fuzz")][int(rng.integers(4))]
            return raw_transform(parent, child, ns)
        if kind == 7:                       # only /tf_static may be stamped 0
            return self.camera(0, pose)
        if kind == 8:
            ahead = float(rng.choice([100.0, 3600.0, float(rng.uniform(2.0, 1e6))]))
            return self.camera(ns + int(ahead * NS), pose)
        if kind == 9:
            latest = self.model.latest("camera_link") or ns
            return self.camera(latest - int(rng.uniform(TF_CACHE + 30, 3600) * NS) // US * US, pose)
        if kind == 10:                      # huge and NaN together: the value check decides
            return raw_transform("map", "camera_link", 0, (1e300, nan, 0.0), (0.0, 0.0, 0.0, 0.0))
        # accepted, counted nowhere: other frames (never one on the probe's chain)
        name = ["fuzz_%d" % int(rng.integers(1000)), "x" * 500, "fraîme/üñí", "odom", "base link", "nul\x00frame"][
            int(rng.integers(6))]
        parent = ["map", "world", "us_image", "fuzz_root", name + "_parent"][int(rng.integers(5))]
        if name in FRAMES or name == parent:
            name = "fuzz_child"
        big = float(rng.choice([1.0, 1e3, 1e9, 1e300]))
        return raw_transform(parent, name, ns, (big, -big, 0.0), (0.0, 0.0, math.sin(0.3), math.cos(0.3)))

    def hostile_static(self):
        rng = self.rng
        kind = int(rng.integers(5))
        if kind == 0:
            return raw_transform("probe", "us_image_fuzz", 0, (float("nan"), 0, 0)), "bad_transform"
        if kind == 1:
            return raw_transform("fuzz_static", "fuzz_static", 0), "bad_transform"
        if kind == 2:
            return raw_transform("", "fuzz_static", 0), "bad_transform"
        if kind == 3:
            return raw_transform("map", "fuzz_static", 0, (0, 0, 0), (0, 0, 0, 0)), "bad_transform"
        return raw_transform("map", "fuzz_static_%d" % int(rng.integers(100)), 0, (1e6, 0, 0)), None

    def hostile_image(self, fresh):
        """(message, reason) of an image the node must refuse, stamped ``fresh`` (after the last
        registered image) unless its kind brings its own stamp."""
        rng, rows, columns = self.rng, self.rows, self.columns
        full = self.tissue[0].tobytes()
        kind = int(rng.integers(12))
        if kind == 0:
            return self.tissue_image(0), "bad_stamp"
        if kind == 1:
            ahead = float(rng.choice([100.0, 3600.0, float(rng.uniform(2.0, 1e5))]))
            return self.tissue_image(now_ns() + int(ahead * NS)), "future_stamp"
        if kind == 2 and self.last_valid:
            old = [self.last_valid, self.last_valid - 1, self.last_valid - 30 * NS, NS][int(rng.integers(4))]
            return self.tissue_image(old), "out_of_order"
        if kind == 3:
            frame = ["", "camera_link", "/us_image", "us_image ", "US_IMAGE", "map", "q" * 1000, "üs_image"][
                int(rng.integers(8))]
            return image(fresh, full, rows, columns, columns, frame=frame), "bad_frame"
        if kind in (4, 5):
            choice = int(rng.integers(12))
            if choice == 0:
                return image(fresh, bytes(2 * rows * columns), rows, columns, 2 * columns, "16UC1"), "bad_encoding"
            if choice == 1:                 # rgb8 whose step is a mono8 one
                return image(fresh, full, rows, columns, columns, "rgb8"), "bad_encoding"
            if choice == 2:
                return image(fresh, full * 3, rows, columns, 3 * columns, "rgb8"), "bad_encoding"
            if choice == 3:
                return image(fresh, full * 2, rows, columns, 2 * columns, "mono16"), "bad_encoding"
            encoding = ["", "8UC1", "bgr8", "MONO8", "mono8 ", "mono8\x00", "\x00", "m" * 10000, "μono8",
                        "mono 8", "yuv422"][choice - 1 if choice < 12 else 0]
            garbage = bytes(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8))
            if int(rng.integers(3)) == 0:
                encoding = garbage.decode("latin-1")
                if encoding == "mono8":
                    encoding = "mono9"
            return image(fresh, full, rows, columns, columns, encoding), "bad_encoding"
        if kind == 6:
            choice = int(rng.integers(4))
            shape = [(0, columns, full), (rows, 0, full), (rows, columns, b""), (0, 0, b"")][choice]
            return image(fresh, shape[2], shape[0], shape[1], columns), "empty_image"
        if kind in (7, 8, 9):
            choice = int(rng.integers(13))
            if choice == 0:
                return image(fresh, b"\x1e", 1, 1, 1), "bad_size"
            if choice in (1, 2, 3, 4, 5, 6):
                r, c = [(rows - 1, columns), (rows, columns + 1), (columns, rows), (rows + 1, columns),
                        (1, columns), (rows, 1)][choice - 1]
                return image(fresh, bytes([30]) * (r * c), r, c, c), "bad_size"
            if choice == 7:                 # one byte short of height·step
                return image(fresh, full[:-1], rows, columns, columns), "bad_size"
            if choice == 8:                 # step shorter than a row
                return image(fresh, full[:(columns - 1) * rows], rows, columns, columns - 1), "bad_size"
            if choice == 9:                 # a row missing
                return image(fresh, full[:(rows - 1) * columns], rows, columns, columns), "bad_size"
            if choice == 10:
                return image(fresh, full, rows, columns, 0), "bad_size"
            if choice == 11:                # dimensions of 4 G pixels, a few bytes
                return image(fresh, b"\x1e" * 64, 2 ** 32 - 1, 2 ** 32 - 1, 2 ** 32 - 1), "bad_size"
            return image(fresh, full, rows, columns, 2 ** 32 - 1), "bad_size"
        # kinds 10, 11 (and 2 before anything registered): a frame of the wrong size and junk bytes
        r, c = int(rng.integers(1, 64)), int(rng.integers(1, 64))
        return image(fresh, bytes(rng.integers(0, 256, r * c, dtype=np.uint8)), r, c, c), "bad_size"

    # --- calculation_node -----------------------------------------------------------------------
    def fuzz_round(self, index, gap=False):
        """Tracker samples (valid, a few far away) with hostile transforms around them, then
        images on those samples (valid, dark, outside) with hostile ones between them; ``gap``:
        the round starts after a tracking outage longer than node/max_tf_gap, and images
        stamped inside it come first."""
        rng = self.rng
        previous = self.model.latest("camera_link")
        start = now_ns() - 200_000 * US
        if previous is not None:
            start = max(previous + 20_000 * US, start)
        if gap:
            start = previous + int((self.max_tf_gap + 0.6) * NS)
            while now_ns() < start + SAMPLES_PER_ROUND * 20_000 * US:
                time.sleep(0.01)
        samples = [start + k * 20_000 * US for k in range(SAMPLES_PER_ROUND)]
        outside = [s + 3_000 * US for s in samples[1::3]]
        items = []
        for k, ns in enumerate(samples):
            scale = 1.0 + 4e-4 if k % 4 == 3 else 1.0          # within tf2's tolerance: normalised, kept
            items.append(([self.camera(ns, self.valid_probe_pose(), scale)], False))
        for ns in outside:
            far = upright_probe_pose(float(rng.choice([0.5, 1e3, 1e9, 1e300])), 0.0, -0.1, 0.0)
            items.append(([self.camera(ns, far)], False))
        if previous is not None:            # a repeat of the latest sample, and past ones within the cache
            items.append(([self.camera(previous, self.valid_probe_pose())], False))
            for _ in range(2):
                past = start - int(rng.uniform(3.0, 60.0) * NS) // US * US
                if not gap or past < previous - 2 * NS:
                    items.append(([self.camera(past, self.valid_probe_pose())], False))
        hostile = []
        clock = now_ns()
        for _ in range(HOSTILE_TF_PER_ROUND):
            batch = [self.hostile_transform(clock) for _ in range(int(rng.choice([1, 1, 1, 1, 2, 5, 20])))]
            hostile.append((batch, False))
        for _ in range(3):
            transform, _reason = self.hostile_static()
            hostile.append(([transform], True))
        order = rng.permutation(len(items) + len(hostile))
        mixed = [(items + hostile)[i] for i in order]
        # The last one is counted: once it is, the node has taken every transform before it.
        mixed.append(([raw_transform("map", "camera_link", clock, (0, 0, 0), (0, 0, 0, 0))], False))
        self.send_tf(mixed)

        # Images in the order the node checks them: last_valid moves as valid ones are added,
        # so each hostile one is stamped after the image registered before it (or, out_of_order, not).
        images = []

        def add_hostile(count):
            for _ in range(count):
                fresh = max(self.last_valid, 1) + int(rng.integers(1, 5_000)) * US
                images.append(self.hostile_image(fresh))

        if gap:                             # inside the outage: interpolated across it, refused
            for k in range(3):
                ns = previous + int((0.25 + 0.25 * k) * NS) // US * US
                self.assertGreater(self.model.gap_at("camera_link", ns), self.max_tf_gap)
                images.append((self.tissue_image(ns), "tf_gap"))
        per_sample = HOSTILE_IMAGES_PER_ROUND // (len(samples) + len(outside))
        for ns in sorted(samples + outside):
            add_hostile(int(rng.integers(per_sample - 1, per_sample + 2)))
            if ns in outside:
                images.append((self.tissue_image(ns), "pose_outside"))
            elif rng.random() < 0.2:
                images.append((image(ns, bytes(self.rows * self.columns), self.rows, self.columns, self.columns),
                               "no_contact"))
            else:
                variant = str(rng.choice(["plain"] * 8 + ["padded", "longer"]))
                images.append((self.tissue_image(ns, variant), None))
                self.last_valid = ns
        self.send_images(images, f"round {index} images")

    def test_1_calculation_node(self):
        ledger = self.ledger
        self.wait_connections(self.tf_pub)
        self.wait_connections(self.image_pub)
        self.wait_connections(self.static_pub)
        self.wait_until(lambda: self.status is not None, 60.0, "calculation_node's status")
        self.wait_until(lambda: self.status.current_path_id == 0 and self.status.paths_suggested == 1, 30.0,
                        "the INITIAL path")

        # Before any tracker sample: images stamped where no transform will ever be (no_tf at once).
        first = now_ns()
        early = [(self.tissue_image(first - (60 - i) * NS), "no_tf") for i in range(20)]
        self.send_images(early, "images before any transform")
        self.fuzz_round(0)

        latencies = []
        for index in range(1, ROUNDS):
            if index % 10 == 4:
                self.outage(index)
                self.fuzz_round(index, gap=True)
            else:
                self.fuzz_round(index)
            if index % 6 == 2:
                latencies.append(self.future_then_valid())
            if index == 10:
                self.button_burst()
            if index in (20, 40):
                self.confirm_burst()
            if index == 30:
                self.flood()
        self.report["latency_after_future_s"] = latencies
        self.assertLessEqual(max(latencies), self.tf_timeout + LATENCY_MARGIN,
                             f"registration after a 100 s / 1 h-ahead transform and image took {latencies} s")

        # The last batch: only valid images, all registered.
        clock = now_ns()
        samples = [max(self.model.latest("camera_link") + 20_000 * US, clock - 100_000 * US) + k * 10_000 * US
                   for k in range(10)]
        self.send_tf([([self.camera(ns, self.valid_probe_pose())], False) for ns in samples] +
                     [([raw_transform("", "camera_link", clock)], False)])
        self.send_images([(self.tissue_image(ns), None) for ns in samples], "final valid images")
        status = self.settle("the end")
        self.assertTrue(rosnode.rosnode_ping("/calculation_node", max_count=1), "calculation_node is not alive")
        self.report["calculation_node"] = {"counted": self.drops(status), "expected": dict(ledger.expected),
                                           "pool": ledger.pool, "registered": status.images_registered,
                                           "hostile_messages": dict(ledger.hostile),
                                           "hostile_transforms": dict(ledger.transforms)}

    def outage(self, index):
        """A tracking outage: images stamped after every sample wait node/tf_timeout for a pose
        that never comes (no_tf); nothing is sent on /tf until they are counted."""
        latest = self.model.latest("camera_link")
        images = []
        for k in range(8):
            ns = max(now_ns(), latest + 50_000 * US) + k * US
            images.append((self.tissue_image(ns), "no_tf"))
        self.send_images(images, f"outage before round {index}")

    def future_then_valid(self):
        """100 s and 1 h ahead: a transform and an image each (refused), then a valid sample
        and image at the clock's time: registered within node/tf_timeout + margin."""
        clock = now_ns()
        self.send_tf([([self.camera(clock + 100 * NS, self.valid_probe_pose())], False),
                      ([self.camera(clock + 3600 * NS, self.valid_probe_pose())], False)])
        for ahead in (100, 3600):
            self.ledger.expected["future_stamp"] += 1
            self.ledger.hostile["image"] += 1
            self.image_pub.publish(self.tissue_image(now_ns() + ahead * NS))
        ns = now_ns()
        transform = self.camera(ns, self.valid_probe_pose())
        self.assertIsNone(self.model.expect(transform, False, ns, self.max_future))
        self.tf_pub.publish(TFMessage(transforms=[transform]))
        registered = self.ledger.registered
        sent = time.monotonic()
        self.ledger.registered += 1
        self.last_valid = ns
        self.image_pub.publish(self.tissue_image(ns))
        self.wait_until(lambda: self.status.images_registered > registered, 10.0, "registration after the future")
        latency = time.monotonic() - sent
        self.settle("after the future stamps")
        return round(latency, 3)

    def confirm_burst(self):
        """50 concurrent confirms of the current path: one completes it, 49 are 'already
        completed'; then stale ids (completed, never suggested, the largest), some concurrent."""
        status = self.status
        current, completed = status.current_path_id, status.paths_completed
        self.assertGreater(status.paths_suggested, completed, f"no path to confirm: {status.next_action}")
        answers, barrier = [], threading.Barrier(50)

        def press(path_id, wait=None):
            if wait is not None:
                wait.wait(timeout=10.0)
            answers.append((path_id, rospy.ServiceProxy("/guide/confirm_path", ConfirmPath)(path_id=path_id)))

        threads = [threading.Thread(target=press, args=(current, barrier)) for _ in range(50)]
        stale_ids = [i for i in range(current)] * 5 + [1000 + i for i in range(20)] + [2 ** 32 - 1] * 5
        threads += [threading.Thread(target=press, args=(i,)) for i in stale_ids[:20]]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=30.0)
        for path_id in stale_ids[20:]:
            press(path_id)
        self.assertEqual(len(answers), 50 + len(stale_ids), "confirm calls unanswered")
        busy = [a.message for _, a in answers if "busy" in a.message]
        self.assertFalse(busy, f"confirms timed out in the node: {busy[:3]}")
        won = [a for i, a in answers if a.success]
        self.assertEqual(len(won), 1, f"{len(won)} confirms of path {current} succeeded: "
                                      f"{[a.message for a in won]}")
        repeats = [a for i, a in answers if i == current and not a.success]
        self.assertEqual(len(repeats), 49)
        for answer in repeats:
            self.assertIn("already completed", answer.message)
        self.ledger.expected["stale_confirm"] += len(answers) - 1
        self.ledger.hostile["confirm"] += len(answers) - 1
        status = self.settle("confirm burst")
        self.assertEqual(status.paths_completed, completed + 1, "paths completed by the burst")
        self.wait_until(lambda: self.status.current_path_id != current, 30.0, "the next path")
        following = self.status.current_path_id
        # A stale id the node took before the winning confirm is answered while the burst's path
        # is still current (a run where one of the 20 concurrent stale calls got in first named
        # it); the winner and the 49 repeats come after the completion and name the next path.
        for path_id, answer in answers:
            allowed = (following,) if path_id == current else (current, following)
            self.assertIn(answer.current_path_id, allowed,
                          f"the answer to a confirm of path {path_id} named path {answer.current_path_id}")
        self.report.setdefault("confirm_bursts", []).append(
            {"path": current, "calls": len(answers), "succeeded": len(won), "next": following,
             "planning_s": round(self.status.last_planning_time, 3)})

    def button_burst(self):
        """RViz's 'path done' button (interactive marker feedback): clicks on markers that do not
        exist and other events on the current one change nothing; 50 clicks on it complete it once,
        the clicks that reach the node before its button is replaced are stale_confirm (the
        others find no marker). One click on the next path's button then completes that one:
        every click before it has been taken."""
        status = self.settle("before the button")
        current, completed = status.current_path_id, status.paths_completed
        self.assertGreater(status.paths_suggested, completed, f"no path to confirm: {status.next_action}")
        self.wait_connections(self.button_pub)
        stale = self.drops(status)["stale_confirm"]

        def feedback(name, event, **fields):
            message = InteractiveMarkerFeedback(client_id="/fuzz", marker_name=name, control_name="done",
                                                event_type=event, **fields)
            message.header.frame_id = "map"
            return message

        nan = float("nan")
        hostile = [feedback(name, InteractiveMarkerFeedback.BUTTON_CLICK)
                   for name in ("path_abc", "path_", "", "path_999999", "path_-1", "fuzz", "PATH_%d" % current,
                                "path_%d " % current, "path_0x0", "path_%d" % (2 ** 40))] * 5
        hostile += [feedback("path_%d" % current, event, pose=Pose(position=Point(nan, 0, 1e300),
                                                                   orientation=Quaternion(0, 0, 0, 0)),
                             menu_entry_id=7)
                    for event in (InteractiveMarkerFeedback.KEEP_ALIVE, InteractiveMarkerFeedback.POSE_UPDATE,
                                  InteractiveMarkerFeedback.MENU_SELECT, InteractiveMarkerFeedback.MOUSE_DOWN,
                                  InteractiveMarkerFeedback.MOUSE_UP, 99)] * 5
        for message in hostile:
            self.button_pub.publish(message)
        for _ in range(50):
            self.button_pub.publish(feedback("path_%d" % current, InteractiveMarkerFeedback.BUTTON_CLICK))
        self.wait_until(lambda: self.status.paths_completed == completed + 1
                        and self.status.current_path_id != current, 30.0, "a click to complete the path")
        following = self.status.current_path_id
        # interactive_markers refuses a client's feedback for 1 s after a marker appears unless its
        # client_id is the marker's last one, "" for a new marker: the click comes as that client.
        click = feedback("path_%d" % following, InteractiveMarkerFeedback.BUTTON_CLICK)
        click.client_id = ""
        self.button_pub.publish(click)
        self.wait_until(lambda: self.status.paths_completed == completed + 2, 30.0,
                        "a click on the next path's button")
        clicked = self.drops()["stale_confirm"] - stale
        self.assertTrue(0 <= clicked <= 49, f"{clicked} stale clicks counted of 49")
        self.ledger.expected["stale_confirm"] += clicked
        self.ledger.hostile["button"] += len(hostile) + 49
        status = self.settle("button burst")
        self.assertEqual(status.paths_completed, completed + 2, "paths completed by the button")
        self.report["button_burst"] = {"path": current, "hostile_feedback": len(hostile), "clicks": 50,
                                       "stale_counted": clicked, "then_path": following}

    def flood(self):
        """50 frames of 4000×4000 (16 MB each) behind images that wait for their pose (one before
        every fifth frame, each holding the main loop up to node/tf_timeout): the queue is bounded
        in bytes (node/queue_bytes), so is the node's memory."""
        self.settle("before the flood")
        pid = node_pid("/calculation_node")
        baseline = rss(pid)
        peak, stop = [baseline], threading.Event()

        def sample():
            while not stop.is_set():
                peak.append(rss(pid))
                time.sleep(0.01)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        size = 4000
        huge = bytes([30]) * (size * size)
        for k in range(50):
            if k % 5 == 0:                  # within node/max_future, after every tracker sample
                self.image_pub.publish(self.tissue_image(now_ns() + int(0.8 * self.max_future * NS)))
            self.image_pub.publish(image(max(self.last_valid, 1) + (k + 1) * US, huge, size, size, size))
        self.ledger.pool += 60
        self.ledger.hostile["image"] += 60
        status = self.settle("flood", timeout=60.0)
        stop.set()
        sampler.join()
        drops = self.drops(status)
        bound = baseline + self.queue_bytes + RSS_ALLOWANCE
        self.report["flood"] = {"rss_baseline_mb": round(baseline / 2 ** 20, 1),
                                "rss_peak_mb": round(max(peak) / 2 ** 20, 1),
                                "bound_mb": round(bound / 2 ** 20, 1),
                                "queue_full": drops["queue_full"], "samples": len(peak)}
        self.assertLess(max(peak), bound, f"RSS {max(peak) / 2 ** 20:.0f} MB while 800 MB of images flooded in "
                                          f"(bound {bound / 2 ** 20:.0f} MB)")
        self.assertGreater(drops["queue_full"], 0, "the flood never filled the queue: the bound was not exercised")
        # One image larger than the whole queue is refused on arrival.
        over = int(math.isqrt(self.queue_bytes)) + 64
        self.send_images([(image(max(self.last_valid, 1) + US, bytes(over * over), over, over, over), "bad_size")],
                         "larger than node/queue_bytes")

    # --- operator_node ------------------------------------------------------------------------
    def path(self, path_id, positions, kind=ScanPathMsg.LINEAR):
        message = ScanPathMsg(id=path_id, kind=kind, expected_gain=1.0, description=f"fuzz path {path_id}")
        message.header.frame_id = "map"
        for x, y in positions:
            pose = upright_probe_pose(x, y, -0.10, 0.0)
            q = quaternion_from_matrix(pose[:3, :3])
            message.poses.append(Pose(position=Point(*pose[:3, 3]), orientation=Quaternion(*q)))
        message.anchor = message.poses[0] if message.poses else Pose(orientation=Quaternion(0, 0, 0, 1))
        return message

    def hostile_path(self, path_id, index, valid_id):
        rng, nan, inf = self.rng, float("nan"), float("inf")
        message = self.path(path_id, [(0.0, 0.01 * k) for k in range(3)])
        pose = message.poses[int(rng.integers(3))]
        kind = index % 10
        if kind == 0:
            setattr(pose.position, "xyz"[int(rng.integers(3))], nan)
        elif kind == 1:
            setattr(pose.orientation, "xyzw"[int(rng.integers(4))], [nan, inf, -inf][int(rng.integers(3))])
        elif kind == 2:
            pose.position.x = [inf, -inf, 1e300, 5e3][int(rng.integers(4))]
        elif kind == 3:
            pose.orientation = Quaternion(0.0, 0.0, 0.0, 0.0)
        elif kind == 4:
            scale = float(rng.choice([2.0, 0.5, 1e-3, 1e6]))
            q = pose.orientation
            pose.orientation = Quaternion(q.x * scale, q.y * scale, q.z * scale, q.w * scale)
        elif kind == 5:
            message.kind = int(rng.choice([4, 9, 128, 255]))
        elif kind == 6:
            message.poses = []
        elif kind == 7:
            message.anchor = Pose(position=Point(nan, 0, 0), orientation=Quaternion(0, 0, 0, 0))
        elif kind == 8:                     # the path being followed again, broken: same id, ignored
            message.id = valid_id
            message.poses[0].position.x = nan
        elif index % 100 == 9:              # 50,000 poses: refused before any is looked at
            message.poses = message.poses * 16_667
        else:
            message.kind = 200
            message.description = "\x00\xff" * 50_000
        return message

    def test_2_operator_node(self):
        confirms = []

        def on_confirm(request):
            confirms.append(request.path_id)
            time.sleep(1.0)                 # a node busy planning: the operator's tf must go on meanwhile
            return ConfirmPathResponse(success=True, message="confirmed", current_path_id=request.path_id + 1)

        service = rospy.Service("/fuzz/operator/confirm_path", ConfirmPath, on_confirm)
        received = []

        def on_tf(message):
            now = time.monotonic()
            for transform in message.transforms:
                t = transform.transform.translation
                received.append((now, transform.child_frame_id, finite_unit(transform), (t.x, t.y, t.z)))

        subscriber = rospy.Subscriber("/fuzz/operator/tf", TFMessage, on_tf, queue_size=1000)
        publisher = rospy.Publisher("/fuzz/operator/scan_path", ScanPathMsg, queue_size=100)
        try:
            self.wait_connections(publisher)
            self.wait_until(lambda: len(received) >= 20, 30.0, "operator_node's tf")
            begin = time.monotonic()
            first = self.path(1000, [(0.01, 0.0), (0.02, 0.0), (0.03, 0.0)])
            publisher.publish(first)
            for index in range(OPERATOR_HOSTILE):
                publisher.publish(self.hostile_path(1001 + index, index, 1000))
                self.ledger.hostile["operator_path"] += 1
                time.sleep(0.005)           # its queue holds 5 paths: one at a time
            self.wait_until(lambda: 1000 in confirms, 30.0, "operator_node to confirm the valid path 1000")
            last = self.path(5000, [(-0.02, 0.02), (-0.025, 0.02), (-0.03, 0.02)])
            publisher.publish(last)
            self.wait_until(lambda: 5000 in confirms, 30.0, "operator_node to confirm the valid path 5000")
            end = time.monotonic()
            true = [r for r in received if r[1] == "sim_probe"]
            self.assertLess(np.linalg.norm(np.array(true[-1][3]) - [-0.03, 0.02, -0.10]), 0.003,
                            f"the simulated probe is at {true[-1][3]}, not at the end of path 5000")
            self.assertTrue(rosnode.rosnode_ping("/operator_node", max_count=1), "operator_node is not alive")
        finally:
            subscriber.unregister()
            service.shutdown()
        self.assertEqual(confirms, [1000, 5000], "operator_node confirmed other paths than the valid ones")
        bad = [r for r in received if not r[2]]
        self.assertFalse(bad, f"{len(bad)} of {len(received)} operator transforms are not finite with a unit "
                              f"quaternion, e.g. {bad[:2]}")
        arrivals = [r[0] for r in received if r[1] == "camera_link" and begin <= r[0] <= end]
        longest = max(np.diff(arrivals)) if len(arrivals) > 1 else math.inf
        self.report["operator_node"] = {"hostile_paths": OPERATOR_HOSTILE, "confirmed": confirms,
                                        "transforms": len(received), "longest_tf_gap_s": round(float(longest), 3)}
        self.assertLess(longest, 0.5, "operator_node's tf stalled")

    # --- simulation_node ---------------------------------------------------------------------
    def test_3_simulation_node(self):
        images, valid, lock = [], set(), threading.Lock()

        def on_image(message):
            arrival = rospy.Time.now().to_nsec()
            images.append((time.monotonic(), message.header.stamp.to_nsec(), arrival,
                           float(np.frombuffer(message.data, np.uint8).mean())))

        subscriber = rospy.Subscriber("/fuzz/sim/image", Image, on_image, queue_size=50, buff_size=2 ** 24)
        tf_pub = rospy.Publisher("/fuzz/sim/tf", TFMessage, queue_size=5000)
        static_pub = rospy.Publisher("/fuzz/sim/tf_static", TFMessage, queue_size=500)
        stop = threading.Event()

        def tracker():                      # the valid poses, 50 Hz, as operator_node would send them
            k = 0
            while not stop.is_set():
                ns = now_ns()
                pose = upright_probe_pose(0.01 * math.sin(0.05 * k), 0.0, -0.10, 0.0)
                with lock:
                    valid.add(ns)
                tf_pub.publish(TFMessage(transforms=[matrix_transform("map", "sim_probe", ns, pose)]))
                k += 1
                time.sleep(0.02)

        def is_valid(ns):
            """A valid pose's stamp (whole µs), as tf2's Python binding gives it back: through
            float seconds, a few hundred ns off."""
            base = ns - ns % US
            with lock:
                return base in valid or base + US in valid

        def rendered_after(ns):
            return any(s > ns and is_valid(s) for _, s, _, _ in images)

        thread = threading.Thread(target=tracker, daemon=True)
        recoveries = []
        try:
            self.wait_connections(tf_pub)
            self.wait_connections(static_pub)
            thread.start()
            self.wait_until(lambda: len(images) > 0, 60.0, "simulation_node's first image")
            rng, nan, inf = self.rng, float("nan"), float("inf")
            pose = upright_probe_pose(0.0, 0.0, -0.10, 0.0)
            for index in range(SIM_HOSTILE):
                ns, kind = now_ns(), index % 12
                if index % 250 == 125:      # ahead of the clock, valid otherwise; one at a time (see below)
                    ahead = [100, 3600, float(rng.uniform(2, 60))][(index // 250) % 3]
                    tf_pub.publish(TFMessage(transforms=[matrix_transform("map", "sim_probe", ns + ahead * NS, pose)]))
                    self.ledger.hostile["sim_tf"] += 1
                    sent = time.monotonic()
                    self.wait_until(lambda: rendered_after(ns), 10.0,
                                    f"simulation_node to render a valid pose after one stamped {ahead} s ahead")
                    recoveries.append(round(time.monotonic() - sent, 3))
                    continue
                if kind == 0:
                    transform = raw_transform("map", "sim_probe", ns, (nan, 0, -0.1))
                elif kind == 1:
                    transform = raw_transform("map", "sim_probe", ns, (0, 0, -0.1), (0, 0, inf, 1))
                elif kind == 2:
                    transform = raw_transform("map", "sim_probe", ns, (0, 0, -0.1), (0, 0, 0, 0))
                elif kind == 3:
                    transform = matrix_transform("map", "sim_probe", ns, pose, float(rng.choice([0.5, 2.0, 1.01])))
                elif kind == 4:
                    transform = raw_transform(["", "map", "sim_probe"][index % 3], ["sim_probe", "", "sim_probe"][
                        index % 3], ns)
                elif kind == 5:
                    transform = matrix_transform("map", "sim_probe", ns - int(rng.uniform(20, 3600) * NS), pose)
                elif kind == 6:
                    transform = matrix_transform("map", "sim_probe", 0, pose)
                elif kind == 7:             # a wrong parent: map → sim_probe is unknown until the next valid pose
                    transform = matrix_transform("odom", "sim_probe", ns, pose)
                elif kind == 8:
                    transform = raw_transform("map", "sim_probe", ns, (float(rng.choice([1e4, 1e9, 1e300])), 0, 0))
                elif kind == 9:
                    transform = raw_transform("map", "fuzz_%d" % (index % 50), ns, (1e6, 0, 0))
                elif kind == 10:
                    static_pub.publish(TFMessage(transforms=[
                        raw_transform("map", "fuzz_static", 0, (nan, 0, 0)) if index % 2 else
                        raw_transform("fuzz_static", "fuzz_static", 0)]))
                    self.ledger.hostile["sim_tf_static"] += 1
                    time.sleep(0.002)
                    continue
                else:                       # the latest valid pose again
                    with lock:
                        latest = max(valid)
                    transform = matrix_transform("map", "sim_probe", latest, pose)
                tf_pub.publish(TFMessage(transforms=[transform]))
                self.ledger.hostile["sim_tf"] += 1
                time.sleep(0.002)
            mark = now_ns()
            self.wait_until(lambda: rendered_after(mark), 10.0, "simulation_node to render after the fuzz")
            self.assertTrue(rosnode.rosnode_ping("/simulation_node", max_count=1), "simulation_node is not alive")
        finally:
            stop.set()
            thread.join()
            subscriber.unregister()
        foreign = [s for _, s, _, _ in images if not is_valid(s)]
        ahead = [(s - a) / NS for _, s, a, _ in images if s - a > self.max_future * NS]
        self.report["simulation_node"] = {"images": len(images), "recovery_after_future_s": recoveries,
                                          "foreign_stamps": len(foreign), "ahead": ahead[:3]}
        self.assertFalse(ahead, f"simulation_node rendered poses stamped ahead of the clock: {ahead[:3]} s")
        self.assertFalse(foreign, f"{len(foreign)} images not stamped with a valid pose's time")
        self.assertTrue(all(mean > 0 for *_, mean in images), "black images")

    def test_5_wrong_parents_on_the_probe_chain(self):
        """Transforms that re-parent a frame of map → camera_link → probe → us_image, or make a
        tracked one static: each counted (under whichever reason), none changes later poses."""
        self.wait_connections(self.tf_pub)
        self.wait_until(lambda: self.status is not None, 30.0, "calculation_node's status")
        dropped, registered = sum(self.status.drop_counts), self.status.images_registered
        clock, pose = now_ns(), upright_probe_pose(0.0, 0.0, -0.10, 0.0)
        wrong = [([raw_transform("map", "probe", clock, (5.0, 0.0, 0.0))], False),
                 ([self.camera(clock - 5_000 * US, pose, parent="odom")], False),
                 ([raw_transform("us_image", "camera_link", clock - 7_000 * US)], False),
                 ([self.camera(0, pose)], True),
                 ([raw_transform("us_image", "probe", 0)], True),
                 ([raw_transform("map", "us_image", 0)], True)]
        for transforms, static in wrong:
            (self.static_pub if static else self.tf_pub).publish(TFMessage(transforms=transforms))
        self.wait_until(lambda: sum(self.status.drop_counts) == dropped + len(wrong), 10.0,
                        f"{len(wrong)} wrong-parent transforms to be counted: {self.drops()}")
        for k in range(3):                  # valid poses still register, at their poses
            ns = now_ns()
            self.tf_pub.publish(TFMessage(transforms=[self.camera(ns, self.valid_probe_pose())]))
            time.sleep(0.05)
            self.image_pub.publish(self.tissue_image(ns))
            self.wait_until(lambda: self.status.images_registered == registered + k + 1, 5.0,
                            f"a valid image after the wrong parents: {self.drops()}")
        gap = self.drops()["tf_gap"]
        before = now_ns()
        while now_ns() < before + int((self.max_tf_gap + 0.6) * NS):
            time.sleep(0.01)
        after = now_ns()
        self.tf_pub.publish(TFMessage(transforms=[self.camera(after, self.valid_probe_pose())]))
        time.sleep(0.05)
        self.image_pub.publish(self.tissue_image((before + after) // 2 // US * US))
        self.wait_until(lambda: self.drops()["tf_gap"] == gap + 1, 5.0,
                        f"an image inside a tracking gap after a static map → camera_link: {self.drops()}")

    def test_4_every_node_alive_and_enough_hostile_messages(self):
        for name in ("/calculation_node", "/operator_node", "/simulation_node"):
            self.assertTrue(rosnode.rosnode_ping(name, max_count=1), f"{name} is not alive")
        total = sum(self.ledger.hostile.values())
        self.report["hostile_messages_total"] = total
        self.assertGreaterEqual(total, MIN_HOSTILE, f"only {total} hostile messages: {dict(self.ledger.hostile)}")


def node_pid(name):
    caller = rospy.get_name()
    uri = rosgraph.Master(caller).lookupNode(name)
    code, message, pid = xmlrpc.client.ServerProxy(uri).getPid(caller)
    if code != 1:
        raise RuntimeError(f"getPid {name}: {message}")
    return int(pid)


def rss(pid):
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for {pid}")


if __name__ == "__main__":
    rospy.init_node("check_fuzz")
    rostest.rosrun("freehand_us_guide", "fuzz", FuzzTest)
