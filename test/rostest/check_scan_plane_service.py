#!/usr/bin/python3
"""rostest driver: publish an analytic inner surface (a sphere, a wall, patches) and a skin cloud,
call the running scan_plane_estimator's service and check its answers against the geometry and the
aim model (the probe's central beam runs from P_s to the voxel, tilted at most max_tilt)."""
import subprocess
import unittest

import numpy as np
import rospy
import rostest
from catkin.find_in_workspaces import find_in_workspaces
from geometry_msgs.msg import Point
from sensor_msgs import point_cloud2
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from freehand_us_guide.geometry import matrix_from_quaternion
from freehand_us_guide.srv import EstimateScanPlane

SERVICE = "/guide/estimate_scan_plane"
CENTRE = np.array([0.0, 0.0, -0.13])   # m, sphere inclusion in map
RADIUS = 0.02                          # m
SPACING = 0.002                        # m, about one voxel between cloud points
SKIN_HEIGHT = -0.10                    # m, the node's flat skin
VIEWPOINT = (0.0, 0.0, 0.0)            # probe above the skin
IMAGE_DEPTH = 0.0687                   # m, the node's default
MAX_TILT = 0.8                         # rad, set in scan_plane_estimator.test (default 60°)
MAX_ANGLE = np.radians(2.0)
BESIDE = np.array([0.2, 0.0, -0.12])   # m, horizontal patch outside the 0.1 m workspace
DEEP = np.array([0.0, 0.0, -0.30])     # m, horizontal patch deeper than the image reaches
ABOVE = np.array([0.0, 0.04, -0.09])   # m, horizontal patch above the skin: no probe can aim up at it
WALL = np.array([-0.045, 0.0, -0.13])  # m, vertical wall x = -45 mm, its normal +x (towards the viewpoint)


def sphere_points(centre: np.ndarray, radius: float) -> np.ndarray:
    """Fibonacci sphere with about SPACING between neighbours."""
    count = int(4.0 * np.pi * radius ** 2 / SPACING ** 2)
    i = np.arange(count)
    z = 1.0 - 2.0 * (i + 0.5) / count
    r = np.sqrt(1.0 - z ** 2)
    golden = np.pi * (3.0 - np.sqrt(5.0)) * i
    return centre + radius * np.stack([r * np.cos(golden), r * np.sin(golden), z], axis=-1)


def patch_points(centre: np.ndarray, half_size: float = 0.01, vertical: bool = False) -> np.ndarray:
    """Horizontal (or, facing x, vertical) square patch at SPACING."""
    grid = np.arange(-half_size, half_size + 1e-9, SPACING)
    u, v = np.meshgrid(grid, grid)
    zero = np.zeros(u.size)
    offsets = [zero, u.ravel(), v.ravel()] if vertical else [u.ravel(), v.ravel(), zero]
    return centre + np.stack(offsets, axis=-1)


def cloud_message(points: np.ndarray) -> PointCloud2:
    header = Header(frame_id="map", stamp=rospy.Time.now())
    return point_cloud2.create_cloud_xyz32(header, points.tolist())


def vector(msg) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z])


def angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def upper_directions() -> np.ndarray:
    """Sphere normals whose lines reach the skin inside the image."""
    polar, azimuth = np.meshgrid(np.radians([0.0, 20.0, 40.0]), np.radians([0.0, 90.0, 180.0, 270.0]))
    polar, azimuth = polar.ravel(), azimuth.ravel()
    return np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=-1)


class ScanPlaneServiceTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.inner = rospy.Publisher("/guide/inner_surface", PointCloud2, queue_size=1, latch=True)
        cls.skin = rospy.Publisher("/guide/skin_surface", PointCloud2, queue_size=1, latch=True)
        rospy.wait_for_service(SERVICE, timeout=30.0)
        cls.estimate = rospy.ServiceProxy(SERVICE, EstimateScanPlane)
        inner = np.concatenate([sphere_points(CENTRE, RADIUS), patch_points(BESIDE), patch_points(DEEP),
                                patch_points(ABOVE), patch_points(WALL, vertical=True)])
        cls.inner.publish(cloud_message(inner))
        top = CENTRE + [0.0, 0.0, RADIUS]
        cls.wait_for(lambda: cls.call([top]).valid[0], "the inner surface never reached the node")

    @classmethod
    def call(cls, voxels, viewpoint=VIEWPOINT):
        return cls.estimate(voxels=[Point(*v) for v in voxels], viewpoint=Point(*viewpoint))

    @staticmethod
    def wait_for(condition, message: str, timeout: float = 10.0):
        deadline = rospy.get_time() + timeout
        while not condition():
            if rospy.get_time() > deadline:
                raise AssertionError(message)
            rospy.sleep(0.1)

    def check_pose(self, response, i: int, voxel: np.ndarray) -> np.ndarray:
        """Probe at P_s aimed at the voxel: z = (P_s − P_v)/|P_s − P_v| within MAX_TILT of n_s, the
        contact line x in the skin's tangent plane, the voxel on the central beam within the image
        depth. Returns the rotation."""
        pose = response.probe_pose[i]
        q = pose.orientation
        self.assertAlmostEqual(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, places=6)
        rotation = matrix_from_quaternion([q.x, q.y, q.z, q.w])
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
        self.assertAlmostEqual(np.linalg.det(rotation), 1.0, places=9)
        skin_point = vector(response.skin_point[i])
        skin_normal = vector(response.skin_normal[i])
        np.testing.assert_allclose(vector(pose.position), skin_point, atol=1e-9)
        offset = skin_point - voxel
        depth = np.linalg.norm(offset)
        self.assertLess(angle(rotation[:, 2], offset), 1e-6)
        self.assertLessEqual(angle(rotation[:, 2], skin_normal), MAX_TILT + 1e-6)
        self.assertAlmostEqual(rotation[:, 0] @ skin_normal, 0.0, places=6)
        np.testing.assert_allclose(rotation.T @ (voxel - skin_point), [0.0, 0.0, -depth], atol=1e-6)
        self.assertLessEqual(depth, IMAGE_DEPTH + 1e-9)
        return rotation

    def test_sphere_on_flat_skin(self):
        directions = upper_directions()
        voxels = CENTRE + RADIUS * directions
        response = self.call(voxels)
        self.assertEqual(len(response.valid), len(voxels))
        for i, (voxel, direction) in enumerate(zip(voxels, directions)):
            self.assertTrue(response.valid[i], response.reason[i])
            self.assertEqual(response.reason[i], "")
            normal = vector(response.inner_normal[i])
            self.assertAlmostEqual(np.linalg.norm(normal), 1.0, places=6)
            self.assertLess(angle(normal, direction), MAX_ANGLE)
            skin_point = vector(response.skin_point[i])
            self.assertAlmostEqual(skin_point[2], SKIN_HEIGHT, delta=SPACING)
            offset = skin_point - voxel  # on the true normal line within one voxel
            self.assertLess(np.linalg.norm(offset - (offset @ direction) * direction), SPACING)
            self.assertLess(angle(vector(response.skin_normal[i]), np.array([0.0, 0.0, 1.0])), 1e-6)
            rotation = self.check_pose(response, i, voxel)
            self.assertLess(angle(rotation[:, 2], normal), 1e-6)  # the beams run along -n_i

    def test_wall_tilts_to_the_limit(self):
        """A vertical wall's normal never meets the skin: the probe tilts MAX_TILT towards it."""
        voxel = WALL + [0.0, 0.002, 0.0]
        response = self.call([voxel])
        self.assertTrue(response.valid[0], response.reason[0])
        normal = vector(response.inner_normal[0])
        self.assertLess(angle(normal, np.array([1.0, 0.0, 0.0])), MAX_ANGLE)
        rotation = self.check_pose(response, 0, voxel)
        self.assertAlmostEqual(angle(rotation[:, 2], np.array([0.0, 0.0, 1.0])), MAX_TILT, delta=np.radians(1.0))
        self.assertAlmostEqual(angle(rotation[:, 2], normal), np.pi / 2 - MAX_TILT, delta=MAX_ANGLE)
        expected_x = voxel[0] + (SKIN_HEIGHT - voxel[2]) * np.tan(MAX_TILT)
        self.assertAlmostEqual(vector(response.skin_point[0])[0], expected_x, delta=1e-4)

    def test_normals_face_the_viewpoint(self):
        voxel = CENTRE + [RADIUS, 0.0, 0.0]
        for viewpoint in [(0.1, 0.0, -0.13), (-0.1, 0.0, -0.13)]:  # outside, then through the sphere
            normal = vector(self.call([voxel], viewpoint).inner_normal[0])
            self.assertGreater(normal @ (np.array(viewpoint) - voxel), 0.0)
            self.assertLess(angle(np.abs(normal), np.array([1.0, 0.0, 0.0])), MAX_ANGLE)

    def test_invalid_reasons(self):
        voxels = [CENTRE + [0.0, 0.0, 0.05], BESIDE, DEEP, ABOVE]
        response = self.call(voxels)
        self.assertEqual(list(response.valid), [False, False, False, False])
        self.assertEqual(list(response.reason), ["too few neighbours", "outside workspace",
                                                 "no skin point within reach", "probe would tilt beyond max_tilt"])
        self.assertEqual(len(response.probe_pose), 4)
        self.assertLess(angle(vector(response.inner_normal[1]), np.array([0.0, 0.0, 1.0])), MAX_ANGLE)
        self.assertEqual(len(self.call([]).valid), 0)

    def test_skin_cloud_then_back_to_flat(self):
        # Skin tilted by atan(0.2) about y through (0, 0, SKIN_HEIGHT), 1 mm grid.
        grid = np.arange(-0.07, 0.07 + 1e-9, 0.001)
        x, y = np.meshgrid(grid, grid)
        skin = np.stack([x.ravel(), y.ravel(), SKIN_HEIGHT + 0.2 * x.ravel()], axis=-1)
        tilted = np.array([-0.2, 0.0, 1.0]) / np.hypot(0.2, 1.0)
        voxel = CENTRE + [0.0, 0.0, RADIUS]
        self.skin.publish(cloud_message(skin))
        self.wait_for(lambda: angle(vector(self.call([voxel]).skin_normal[0]), tilted) < MAX_ANGLE,
                      "the skin cloud never changed the skin normal")
        response = self.call([voxel])
        self.assertTrue(response.valid[0], response.reason[0])
        skin_point = vector(response.skin_point[0])
        self.assertAlmostEqual((skin_point - [0.0, 0.0, SKIN_HEIGHT]) @ tilted, 0.0, delta=SPACING)
        self.assertAlmostEqual(skin_point[0], 0.0, delta=SPACING)  # straight up the sphere's top normal
        self.check_pose(response, 0, voxel)

        self.skin.publish(cloud_message(np.zeros((0, 3))))
        self.wait_for(lambda: vector(self.call([voxel]).skin_normal[0])[2] > 1.0 - 1e-9,
                      "an empty skin cloud did not restore the flat skin")

    def test_bad_parameter_stops_the_node(self):
        (binary,) = find_in_workspaces(project="freehand_us_guide", path="scan_plane_estimator_node",
                                       first_match_only=True)
        cases = [("_min_neighbours:=50", "min_neighbours must be in [3, 20]"),
                 ("_max_tilt:=1.5", "max_tilt must be in [0, 1.39626] rad, got 1.5")]
        for i, (argument, message) in enumerate(cases):  # a private parameter stays on the server: one name each
            result = subprocess.run([binary, f"__name:=bad_estimator_{i}", argument],
                                    capture_output=True, text=True, timeout=30)
            self.assertNotEqual(result.returncode, 0)
            self.assertIn(message, result.stdout + result.stderr)


if __name__ == "__main__":
    rospy.init_node("check_scan_plane_service")
    rostest.rosrun("freehand_us_guide", "scan_plane_estimator", ScanPlaneServiceTest)
