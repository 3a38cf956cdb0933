#!/usr/bin/python3
"""rostest driver for estimator_fuzz.test: 3,150 malformed clouds mixed with 300 valid ones on
/guide/inner_surface and /guide/skin_surface, and 212 service calls (oversized, NaN/Inf voxels and
viewpoints, far voxels, empty, valid), all over 127.0.0.1. Then, with numbers: the node is alive
and answers a valid query as check_scan_plane_service expects; every /diagnostics counter equals
what was sent, per topic and reason (the reasons never sent at 0); the warnings are throttled
and name each reason; the node's TCPROS server listens on 127.0.0.1 only."""
import random
import time
import unittest
from collections import Counter

import numpy as np
import rosgraph
import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from rosgraph_msgs.msg import Log
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

import check_scan_plane_service as reference  # the analytic surfaces and what the answers must be
from freehand_us_guide.geometry import matrix_from_quaternion
from freehand_us_guide.srv import EstimateScanPlane

SERVICE = "/guide/estimate_scan_plane"
NODE = "/scan_plane_estimator"
TOPICS = {"inner_surface": "/guide/inner_surface", "skin_surface": "/guide/skin_surface"}
MAX_QUERIES = 10000        # config/scan_plane_estimator.yaml
MAX_CLOUD_POINTS = 1000000  # config/scan_plane_estimator.yaml
MAX_TILT = np.radians(60.0)  # config/scan_plane_estimator.yaml
PER_FAMILY = 150           # malformed clouds of each kind on each topic
VALID_PER_TOPIC = 150
BATCH = 300                # per topic and round; the node's cloud_queue_size is 400 in the .test
WARN_PERIOD = 5.0          # s, the node's per-reason throttle
FLOAT32, FLOAT64, INT32 = PointField.FLOAT32, PointField.FLOAT64, PointField.INT32
REASONS = ["too_large", "bad_row_step", "bad_data_size", "bad_endianness", "missing_field", "duplicate_field",
           "bad_field_type", "bad_field_offset", "out_of_range", "no_finite_points", "too_few_skin_points",
           "internal_error"]


def xyz_fields(order="xyz", offsets=(0, 4, 8)):
    return [PointField(name, offset, FLOAT32, 1) for name, offset in zip(order, offsets)]


def cloud(points, fields=None, point_step=12, height=1, row_padding=0) -> PointCloud2:
    """Little-endian PointCloud2 of the points, x, y, z written where ``fields`` put them."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = xyz_fields() if fields is None else fields
    width = len(points) // height if height else 0
    records = np.zeros((height, width, point_step), dtype=np.uint8)
    for axis, name in enumerate("xyz"):
        field = next(f for f in fields if f.name == name)
        values = np.ascontiguousarray(points[:, axis].reshape(height, width)).astype("<f4")
        records[:, :, field.offset:field.offset + 4] = values.view(np.uint8).reshape(height, width, 4)
    rows = np.concatenate([records.reshape(height, -1), np.zeros((height, row_padding), np.uint8)], axis=1)
    message = PointCloud2(header=Header(frame_id="map", stamp=rospy.Time.now()), height=height, width=width,
                          fields=fields, is_bigendian=False, point_step=point_step,
                          row_step=width * point_step + row_padding, is_dense=False)
    message.data = rows.tobytes()
    return message


def small_patch() -> np.ndarray:
    """30 points 1 mm apart: the base of the malformed clouds (their content never matters)."""
    return reference.patch_points(np.array([0.0, 0.0, -0.12]), half_size=0.005)[:30]


def malformed(kind: str, i: int) -> PointCloud2:
    """The i-th malformed cloud of a kind; each is refused for exactly that reason."""
    points = small_patch()
    message = cloud(points)
    if kind == "bad_data_size":
        variant = i % 4
        if variant == 0:    # the crash of issue 17: width·point_step beyond the data (the
            # unchecked node survived 1,027 × 12 bytes for 360 and segfaulted at 100,000 × 12)
            message.width += [1 + i % 997, 100000 + i, 999000 + i % 970][(i // 4) % 3]
            message.row_step = message.width * message.point_step
        elif variant == 1:  # one byte short
            message.data = message.data[:-1]
        elif variant == 2:  # one byte long
            message.data = message.data + b"\x00"
        else:               # two rows announced, one sent
            message.height = 2
    elif kind == "bad_row_step":
        message.row_step = message.width * message.point_step - 1 - i % 7
    elif kind == "too_large":
        if i % 2:
            message.width, message.height = 2 ** 32 - 1, 2 ** 32 - 1  # 2^64 points, no overflow
        else:
            message.width, message.height = MAX_CLOUD_POINTS + 1 + i, 1
        message.row_step = 0
    elif kind == "bad_endianness":
        message.is_bigendian = True
    elif kind == "missing_field":
        missing = "xyz"[i % 3]
        message.fields = [f for f in message.fields if f.name != missing] if i % 2 else \
            [PointField("intensity" if f.name == missing else f.name, f.offset, f.datatype, f.count)
             for f in message.fields]
    elif kind == "duplicate_field":
        message.fields = message.fields + [PointField("xyz"[i % 3], 0, FLOAT32, 1)]
    elif kind == "bad_field_type":
        axis = i % 3
        datatype, count = [(FLOAT64, 1), (INT32, 1), (FLOAT32, 0), (FLOAT32, 3)][i % 4]
        message.fields[axis] = PointField("xyz"[axis], message.fields[axis].offset, datatype, count)
    elif kind == "bad_field_offset":
        axis = i % 3
        offset = [9, 12, 2 ** 32 - 1, 100 + i][i % 4]
        message.fields[axis] = PointField("xyz"[axis], offset, FLOAT32, 1)
    elif kind == "out_of_range":
        points = points.copy()
        points[i % 30, i % 3] = [1.0e4, -3.0e38, 1001.0][i % 3]
        message = cloud(points)
    elif kind == "no_finite_points":
        message = cloud(np.full((10 + i % 20, 3), [np.nan, np.inf, -np.inf][i % 3]))
    elif kind == "too_few_skin_points":
        message = cloud(np.concatenate([points[:1 + i % 2], np.full((i % 5, 3), np.nan)]))
    else:
        raise ValueError(kind)
    return message


def inner_reference() -> np.ndarray:
    """check_scan_plane_service's inner surface: sphere, beside, deep, above and wall patches."""
    return np.concatenate([reference.sphere_points(reference.CENTRE, reference.RADIUS),
                           reference.patch_points(reference.BESIDE), reference.patch_points(reference.DEEP),
                           reference.patch_points(reference.ABOVE),
                           reference.patch_points(reference.WALL, vertical=True)])


def valid_inner(i: int, points: np.ndarray):
    """The same point set in other valid layouts; returns the message and its NaN points."""
    variant = i % 4
    if variant == 1:  # NaN points among them: dropped, counted
        nans = 1 + i % 9
        return cloud(np.concatenate([points, np.full((nans, 3), np.nan)])), nans
    if variant == 2:  # 16-byte points, fields z, y, x, an extra field
        fields = xyz_fields("zyx", (0, 4, 8)) + [PointField("intensity", 12, FLOAT32, 1)]
        return cloud(points, fields, point_step=16), 0
    if variant == 3 and len(points) % 2 == 0:  # organised, padded rows
        return cloud(points, height=2, row_padding=8), 0
    return cloud(points), 0


def valid_skin(i: int):
    """A flat skin patch at the node's skin height (with NaNs now and then), or empty: flat skin."""
    grid = np.arange(-0.06, 0.06 + 1e-9, 0.005)
    x, y = np.meshgrid(grid, grid)
    patch = np.stack([x.ravel(), y.ravel(), np.full(x.size, reference.SKIN_HEIGHT)], axis=-1)
    if i % 3 == 0:
        return cloud(np.zeros((0, 3))), 0
    nans = i % 4
    return cloud(np.concatenate([patch, np.full((nans, 3), np.nan)])), nans


def listening_addresses(port: int) -> set:
    """Local IPv4 addresses listening on a TCP port (/proc/net/tcp, state 0A)."""
    found = set()
    with open("/proc/net/tcp") as table:
        for line in table.readlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, local_port = local.split(":")
            if state == "0A" and int(local_port, 16) == port:
                found.add(".".join(str(int(address[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


class EstimatorFuzzTest(unittest.TestCase):
    def setUp(self):
        self.values, self.diagnostics_seen = {}, 0
        self.warnings = []
        rospy.Subscriber("/diagnostics", DiagnosticArray, self._on_diagnostics, queue_size=20)
        rosout = rospy.Subscriber("/rosout", Log, self._on_log, queue_size=1000)
        self.publishers = {name: rospy.Publisher(topic, PointCloud2, queue_size=2 * BATCH)
                           for name, topic in TOPICS.items()}
        rospy.wait_for_service(SERVICE, timeout=30.0)
        self.proxy = rospy.ServiceProxy(SERVICE, EstimateScanPlane)
        self.wait(lambda: all(p.get_num_connections() > 0 for p in self.publishers.values()) and self.values,
                  30.0, "the node never subscribed to both cloud topics or published diagnostics")
        node_uri = rosgraph.Master("/check_estimator_fuzz").lookupNode(NODE)  # its warnings must reach us
        self.wait(lambda: any(info[1] == node_uri for info in rosout.impl.get_stats_info()), 30.0,
                  "the node's /rosout never connected")
        self.sent = {name: Counter() for name in TOPICS}
        self.expected_service = Counter()

    def _on_diagnostics(self, array):
        for status in array.status:
            if status.name == "scan_plane_estimator":
                self.values = {v.key: v.value for v in status.values}
                self.diagnostics_seen += 1

    def _on_log(self, log):
        if log.name == NODE and log.level == Log.WARN:
            self.warnings.append(log.msg)

    @staticmethod
    def wait(condition, timeout, message):
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(message)
            time.sleep(0.05)

    def counter(self, key) -> int:
        return int(self.values.get(key, -1))

    def processed(self, topic) -> int:
        return self.counter(f"{topic}_accepted") + sum(self.counter(f"{topic}_dropped_{r}") for r in REASONS)

    def call(self, voxels, viewpoint=reference.VIEWPOINT):
        return self.proxy(voxels=[Point(*map(float, v)) for v in voxels], viewpoint=Point(*map(float, viewpoint)))

    # --- the service calls, mixed into the cloud rounds -----------------------------------------
    def service_calls(self):
        top = reference.CENTRE + [0.0, 0.0, reference.RADIUS]
        directions = reference.upper_directions()
        sphere = reference.CENTRE + reference.RADIUS * directions
        nan, inf = float("nan"), float("inf")
        calls = []
        for i in range(40):  # oversized: refused whole, the client sees a ServiceException
            calls.append(("oversized", MAX_QUERIES + 1 + 250 * i))
        calls.append(("oversized", 200000))  # the request
        calls.append(("at_limit", MAX_QUERIES))
        for i in range(60):  # per voxel: NaN, Inf, far, among valid ones
            bad = [(nan, 0.0, -0.12), (0.0, inf, -0.12), (0.0, 0.0, -inf), (2.0e3, 0.0, -0.12), (0.0, -1e300, 0.0)]
            calls.append(("mixed", [top, bad[i % 5], top, bad[(i + 2) % 5]]))
        for i in range(20):
            calls.append(("bad_viewpoint", [(nan, 0.0, 0.0), (0.0, inf, 0.0), (0.0, 0.0, -inf)][i % 3]))
        calls.extend([("empty", None)] * 40)
        calls.extend([("valid", sphere)] * 49)
        random.Random(4).shuffle(calls)
        return calls, top, sphere

    def do_call(self, kind, argument, top, sphere):
        if kind == "oversized":
            voxels = np.tile(top, (argument, 1))
            start = time.monotonic()
            with self.assertRaises(rospy.ServiceException, msg=f"{argument} voxels answered"):
                self.call(voxels)
            self.expected_service["requests_dropped_oversized"] += 1
            if argument == 200000:
                self.refuse_200k_s = time.monotonic() - start
        elif kind == "at_limit":
            response = self.call(np.tile(top, (argument, 1)))
            self.assertEqual(len(response.valid), argument)
            self.assertTrue(all(response.valid))
            self.expected_service.update(requests_served=1, voxels_answered=argument)
        elif kind == "mixed":
            response = self.call(argument)
            expected_reasons = []
            for voxel in argument:
                voxel = np.asarray(voxel, dtype=float)
                if not np.all(np.isfinite(voxel)):
                    expected_reasons.append("non-finite voxel")
                    self.expected_service["voxels_non_finite_voxel"] += 1
                elif np.max(np.abs(voxel)) > 1000.0:
                    expected_reasons.append("voxel out of range")
                    self.expected_service["voxels_voxel_out_of_range"] += 1
                else:
                    expected_reasons.append("")
            self.assertEqual(list(response.reason), expected_reasons)
            self.assertEqual(list(response.valid), [r == "" for r in expected_reasons])
            self.assertEqual(vector(response.skin_point[0]).tolist(), vector(response.skin_point[2]).tolist())
            self.expected_service.update(requests_served=1, voxels_answered=len(argument))
        elif kind == "bad_viewpoint":
            response = self.call([top, top, sphere[3]], viewpoint=argument)
            self.assertEqual(list(response.reason), ["non-finite viewpoint"] * 3)
            self.assertEqual(list(response.valid), [False] * 3)
            self.expected_service.update(requests_served=1, voxels_answered=3, voxels_non_finite_viewpoint=3)
        elif kind == "empty":
            response = self.call([])
            self.assertEqual((len(response.valid), len(response.reason), len(response.probe_pose)), (0, 0, 0))
            self.expected_service["requests_served"] += 1
        else:
            response = self.call(argument)
            self.assertEqual(list(response.valid), [True] * len(argument), list(response.reason))
            self.expected_service.update(requests_served=1, voxels_answered=len(argument))

    # --- the final valid query: check_scan_plane_service's test_sphere_on_flat_skin --------------
    def check_sphere_on_flat_skin(self):
        directions = reference.upper_directions()
        voxels = reference.CENTRE + reference.RADIUS * directions
        response = self.call(voxels)
        self.assertEqual(len(response.valid), len(voxels))
        for i, (voxel, direction) in enumerate(zip(voxels, directions)):
            self.assertTrue(response.valid[i], response.reason[i])
            normal = vector(response.inner_normal[i])
            self.assertLess(reference.angle(normal, direction), reference.MAX_ANGLE)
            skin_point = vector(response.skin_point[i])
            self.assertAlmostEqual(skin_point[2], reference.SKIN_HEIGHT, delta=reference.SPACING)
            offset = skin_point - voxel
            self.assertLess(np.linalg.norm(offset - (offset @ direction) * direction), reference.SPACING)
            self.assertLess(reference.angle(vector(response.skin_normal[i]), np.array([0.0, 0.0, 1.0])), 1e-6)
            q = response.probe_pose[i].orientation
            rotation = matrix_from_quaternion([q.x, q.y, q.z, q.w])
            self.assertLess(reference.angle(rotation[:, 2], offset), 1e-6)
            self.assertLess(reference.angle(rotation[:, 2], normal), 1e-6)
            self.assertLessEqual(reference.angle(rotation[:, 2], np.array([0.0, 0.0, 1.0])), MAX_TILT + 1e-6)
            self.assertLessEqual(np.linalg.norm(offset), reference.IMAGE_DEPTH + 1e-9)

    def test_hostile_clouds_and_requests(self):
        start = time.monotonic()
        points = inner_reference()
        families = ["bad_data_size", "bad_row_step", "too_large", "bad_endianness", "missing_field",
                    "duplicate_field", "bad_field_type", "bad_field_offset", "out_of_range", "no_finite_points"]
        plans = {}
        for topic in TOPICS:
            kinds = families + (["too_few_skin_points"] if topic == "skin_surface" else [])
            plan = [("bad", kind, i) for kind in kinds for i in range(PER_FAMILY)]
            plan += [("valid", topic, i) for i in range(VALID_PER_TOPIC)]
            random.Random(17).shuffle(plan)
            plans[topic] = plan
        # Last of all a valid cloud whose result the final check knows: the reference surface, the flat skin.
        plans["inner_surface"].append(("valid", "inner_surface", 0))
        plans["skin_surface"].append(("valid", "skin_surface", 0))
        calls, top, sphere = self.service_calls()
        rounds = max(len(plan) for plan in plans.values()) // BATCH + 1
        calls_per_round = len(calls) // rounds + 1

        for round_index in range(rounds):
            for topic, plan in plans.items():
                for what, kind, i in plan[round_index * BATCH:(round_index + 1) * BATCH]:
                    if what == "bad":
                        message = malformed(kind, i)
                        self.sent[topic][f"dropped_{kind}"] += 1
                    elif topic == "inner_surface":
                        message, nans = valid_inner(i, points)
                        self.sent[topic].update(accepted=1, non_finite_points=nans)
                    else:
                        message, nans = valid_skin(i)
                        self.sent[topic].update(accepted=1, non_finite_points=nans)
                    self.publishers[topic].publish(message)
            for kind, argument in calls[round_index * calls_per_round:(round_index + 1) * calls_per_round]:
                self.do_call(kind, argument, top, sphere)
            # Each round is processed before the next is sent: nothing can overflow the node's queue.
            sent = {topic: sum(v for k, v in self.sent[topic].items() if k != "non_finite_points") for topic in TOPICS}
            self.wait(lambda: all(self.processed(topic) == sent[topic] for topic in TOPICS), 20.0,
                      f"round {round_index}: processed {[self.processed(t) for t in TOPICS]}, sent {sent}")

        bad_clouds = sum(v for topic in TOPICS for k, v in self.sent[topic].items() if k.startswith("dropped_"))
        valid_clouds = sum(self.sent[topic]["accepted"] for topic in TOPICS)
        self.assertGreaterEqual(bad_clouds, 3000)
        self.assertGreaterEqual(len(calls), 200)

        # Alive, and answering as before the storm.
        self.check_sphere_on_flat_skin()
        self.expected_service.update(requests_served=1, voxels_answered=len(reference.upper_directions()))
        served = self.expected_service["requests_served"]
        self.wait(lambda: self.counter("requests_served") == served, 5.0,
                  f"requests_served {self.counter('requests_served')}, expected {served}")

        # Every counter equals what was sent; the reasons not sent are 0.
        for topic in TOPICS:
            for reason in REASONS:
                key = f"dropped_{reason}"
                self.assertEqual(self.counter(f"{topic}_{key}"), self.sent[topic][key], f"{topic}_{key}")
            self.assertEqual(self.counter(f"{topic}_accepted"), self.sent[topic]["accepted"], topic)
            self.assertEqual(self.counter(f"{topic}_non_finite_points"), self.sent[topic]["non_finite_points"], topic)
        self.assertEqual(self.counter("inner_surface_points"), len(points))
        self.assertEqual(self.counter("skin_surface_points"), 0)
        for key in ["requests_served", "requests_dropped_oversized", "voxels_answered", "voxels_non_finite_voxel",
                    "voxels_non_finite_viewpoint", "voxels_voxel_out_of_range"]:
            self.assertEqual(self.counter(key), self.expected_service[key], key)

        # Throttled: at most one warning per topic and reason each WARN_PERIOD, and every reason named.
        elapsed = time.monotonic() - start
        time.sleep(0.5)  # the last warnings on their way through /rosout
        kinds_sent = sum(1 for topic in TOPICS for k, v in self.sent[topic].items() if k.startswith("dropped_") and v)
        keys = kinds_sent + 2 + 1  # + NaN points on both topics + oversized requests
        self.assertLessEqual(len(self.warnings), keys * (elapsed / WARN_PERIOD + 1))
        for topic in TOPICS:
            for key in self.sent[topic]:
                if key.startswith("dropped_"):
                    reason = key[len("dropped_"):]
                    self.assertTrue(any(f"{topic} cloud refused ({reason}:" in w for w in self.warnings), key)
        self.assertTrue(any("200000 voxels, at most 10000" in w or "voxels, at most 10000" in w for w in self.warnings))

        # Loopback: the service URI and the TCPROS listener; the XML-RPC server only reported.
        service_uri = rosgraph.Master("/check_estimator_fuzz").lookupService(SERVICE)
        host, port = service_uri[len("rosrpc://"):].rsplit(":", 1)
        self.assertEqual(host, "127.0.0.1")
        self.assertEqual(listening_addresses(int(port)), {"127.0.0.1"})
        node_uri = rosgraph.Master("/check_estimator_fuzz").lookupNode(NODE)
        xmlrpc = listening_addresses(int(node_uri.rstrip("/").rsplit(":", 1)[1]))
        rospy.loginfo(f"estimator_fuzz: {bad_clouds} malformed and {valid_clouds} valid clouds, {len(calls) + 1} "
                      f"service calls in {elapsed:.1f} s; {len(self.warnings)} warnings; 200,000 voxels refused "
                      f"in {self.refuse_200k_s:.2f} s; TCPROS {service_uri} listens on 127.0.0.1, "
                      f"XML-RPC {node_uri} on {sorted(xmlrpc)}")
        print(f"[estimator_fuzz] sent {dict(self.sent['inner_surface'])} on inner_surface, "
              f"{dict(self.sent['skin_surface'])} on skin_surface; service {dict(self.expected_service)}; "
              f"warnings {len(self.warnings)}; XML-RPC listens on {sorted(xmlrpc)}")


def vector(msg) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z])


if __name__ == "__main__":
    rospy.init_node("check_estimator_fuzz")
    rostest.rosrun("freehand_us_guide", "estimator_fuzz", EstimatorFuzzTest)
