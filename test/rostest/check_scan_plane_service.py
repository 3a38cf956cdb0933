#!/usr/bin/python3
"""rostest driver: publish an analytic inner surface (a sphere) and a skin cloud, call the
running scan_plane_estimator's service and check its answers against the geometry."""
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
MAX_ANGLE = np.radians(2.0)
BESIDE = np.array([0.2, 0.0, -0.12])   # m, horizontal patch outside the 0.1 m workspace
DEEP = np.array([0.0, 0.0, -0.30])     # m, horizontal patch deeper than the image reaches


def sphere_points(centre: np.ndarray, radius: float) -> np.ndarray:
    """Fibonacci sphere with about SPACING between neighbours."""
    count = int(4.0 * np.pi * radius ** 2 / SPACING ** 2)
    i = np.arange(count)
    z = 1.0 - 2.0 * (i + 0.5) / count
    r = np.sqrt(1.0 - z ** 2)
    golden = np.pi * (3.0 - np.sqrt(5.0)) * i
    return centre + radius * np.stack([r * np.cos(golden), r * np.sin(golden), z], axis=-1)


def patch_points(centre: np.ndarray, half_size: float = 0.01) -> np.ndarray:
    """Horizontal square patch at SPACING."""
    grid = np.arange(-half_size, half_size + 1e-9, SPACING)
    x, y = np.meshgrid(grid, grid)
    return centre + np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)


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
        inner = np.concatenate([sphere_points(CENTRE, RADIUS), patch_points(BESIDE), patch_points(DEEP)])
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

    def check_pose(self, response, i: int, voxel: np.ndarray):
        """Probe z along n_s at P_s, the voxel inside the image plane, n_i in that plane."""
        pose = response.probe_pose[i]
        q = pose.orientation
        self.assertAlmostEqual(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, places=6)
        rotation = matrix_from_quaternion([q.x, q.y, q.z, q.w])
        np.testing.assert_allclose(vector(pose.position), vector(response.skin_point[i]), atol=1e-9)
        self.assertLess(angle(rotation[:, 2], vector(response.skin_normal[i])), 1e-6)
        in_probe = rotation.T @ (voxel - vector(pose.position))
        self.assertAlmostEqual(in_probe[1], 0.0, places=6)
        self.assertTrue(0.0 <= -in_probe[2] <= 0.0687 + 1e-9, f"depth {-in_probe[2]}")
        self.assertLessEqual(abs(in_probe[0]), 0.0295 + 1e-9)
        self.assertLess(np.arcsin(min(1.0, abs(rotation[:, 1] @ vector(response.inner_normal[i])))), MAX_ANGLE)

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
            self.check_pose(response, i, voxel)

    def test_normals_face_the_viewpoint(self):
        voxel = CENTRE + [RADIUS, 0.0, 0.0]
        for viewpoint in [(0.1, 0.0, -0.13), (-0.1, 0.0, -0.13)]:  # outside, then through the sphere
            normal = vector(self.call([voxel], viewpoint).inner_normal[0])
            self.assertGreater(normal @ (np.array(viewpoint) - voxel), 0.0)
            self.assertLess(angle(np.abs(normal), np.array([1.0, 0.0, 0.0])), MAX_ANGLE)

    def test_invalid_reasons(self):
        voxels = [CENTRE + [0.0, 0.0, 0.05], BESIDE, DEEP]
        response = self.call(voxels)
        self.assertEqual(list(response.valid), [False, False, False])
        self.assertEqual(list(response.reason),
                         ["too few neighbours", "outside workspace", "no skin point within reach"])
        self.assertEqual(len(response.probe_pose), 3)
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
        result = subprocess.run([binary, "__name:=bad_estimator", "_min_neighbours:=50"],
                                capture_output=True, text=True, timeout=30)
        self.assertNotEqual(result.returncode, 0)
        self.assertIn("min_neighbours must be in [3, 20]", result.stdout + result.stderr)


if __name__ == "__main__":
    rospy.init_node("check_scan_plane_service")
    rostest.rosrun("freehand_us_guide", "scan_plane_estimator", ScanPlaneServiceTest)
