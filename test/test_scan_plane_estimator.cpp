// Scan-plane estimator on analytic clouds (plane, sphere, cylinder) with known normals.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <set>
#include <stdexcept>

#include <gtest/gtest.h>

#include "freehand_us_guide/scan_plane_estimator.h"

using freehand_us_guide::Cloud;
using freehand_us_guide::CloudField;
using freehand_us_guide::CloudLayout;
using freehand_us_guide::CloudProblem;
using freehand_us_guide::CloudReading;
using freehand_us_guide::kFloat32;
using freehand_us_guide::ScanPlane;
using freehand_us_guide::ScanPlaneConfig;
using freehand_us_guide::ScanPlaneEstimator;
using Eigen::Vector3d;
namespace reason = freehand_us_guide::reason;

namespace
{
constexpr double kPi = 3.14159265358979323846;
constexpr double kDegree = kPi / 180.0;
constexpr double kVoxel = 0.002;   // m, voxel edge and cloud spacing of the calculation node
constexpr double kSkin = -0.10;    // m, default flat skin height
const Vector3d kViewpoint(0.0, 0.0, 0.0);  // probe above the skin
const Vector3d kSphereCentre(0.0, 0.0, -0.13);
constexpr double kSphereRadius = 0.02;
constexpr double kCylinderRadius = 0.015;

double angleBetween(const Vector3d& a, const Vector3d& b)
{
  return std::atan2(a.cross(b).norm(), a.dot(b));
}

// Tilt of the probe: angle between its axis and the skin normal.
double tiltOf(const ScanPlane& plane)
{
  return angleBetween(plane.probe_pose.linear().col(2), plane.skin_normal);
}

// Angle of incidence of the (parallel) beams on the inner surface.
double incidenceOf(const ScanPlane& plane)
{
  return angleBetween(plane.probe_pose.linear().col(2), plane.inner_normal);
}

// The aim model: a right-handed frame at P_s, axis from P_v to P_s within max_tilt of n_s, contact
// line in the skin's tangent plane, P_v on the central beam no deeper than the image.
void expectAimedAt(const ScanPlane& plane, const Vector3d& voxel, const ScanPlaneConfig& config)
{
  const Eigen::Matrix3d rotation = plane.probe_pose.linear();
  EXPECT_LT((rotation.transpose() * rotation - Eigen::Matrix3d::Identity()).norm(), 1e-9);
  EXPECT_NEAR(rotation.determinant(), 1.0, 1e-9);
  EXPECT_LT((plane.probe_pose.translation() - plane.skin_point).norm(), 1e-12);
  EXPECT_LT((rotation.col(2) - (plane.skin_point - voxel).normalized()).norm(), 1e-9);
  EXPECT_LE(tiltOf(plane), config.max_tilt + 1e-6);
  EXPECT_NEAR(rotation.col(0).dot(plane.skin_normal), 0.0, 1e-9);
  const double depth = (plane.skin_point - voxel).norm();
  EXPECT_LT((plane.probe_pose.inverse() * voxel - Vector3d(0.0, 0.0, -depth)).norm(), 1e-9);
  EXPECT_LE(depth, config.image_depth + 1e-9);
}

// Angle between a direction and the image plane (probe x–z plane) of a pose.
double angleToImagePlane(const Eigen::Isometry3d& pose, const Vector3d& direction)
{
  return std::asin(std::min(1.0, std::abs(pose.linear().col(1).dot(direction.normalized()))));
}

Cloud::Ptr jitter(Cloud::Ptr cloud, double sigma, unsigned seed)
{
  std::mt19937 generator(seed);
  std::normal_distribution<float> noise(0.0f, static_cast<float>(sigma));
  for (auto& point : *cloud)
  {
    point.x += noise(generator);
    point.y += noise(generator);
    point.z += noise(generator);
  }
  return cloud;
}

// Square patch of a plane through centre with the given unit normal.
Cloud::Ptr planeCloud(const Vector3d& centre, const Vector3d& normal, double half_size, double spacing = kVoxel)
{
  const Vector3d u = normal.unitOrthogonal();
  const Vector3d v = normal.cross(u);
  Cloud::Ptr cloud(new Cloud);
  const int steps = static_cast<int>(std::round(half_size / spacing));
  for (int i = -steps; i <= steps; ++i)
    for (int j = -steps; j <= steps; ++j)
    {
      const Vector3d p = centre + i * spacing * u + j * spacing * v;
      cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
    }
  return cloud;
}

// Fibonacci sphere with about kVoxel spacing.
Cloud::Ptr sphereCloud(const Vector3d& centre, double radius)
{
  const int count = static_cast<int>(4.0 * kPi * radius * radius / (kVoxel * kVoxel));
  const double golden = kPi * (3.0 - std::sqrt(5.0));
  Cloud::Ptr cloud(new Cloud);
  for (int i = 0; i < count; ++i)
  {
    const double z = 1.0 - 2.0 * (i + 0.5) / count;
    const double r = std::sqrt(1.0 - z * z);
    const Vector3d p = centre + radius * Vector3d(r * std::cos(golden * i), r * std::sin(golden * i), z);
    cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  }
  return cloud;
}

// Cylinder of the given radius along map y, length 2·half_length, about kVoxel spacing.
Cloud::Ptr cylinderCloud(const Vector3d& centre, double radius, double half_length)
{
  const int around = static_cast<int>(std::round(2.0 * kPi * radius / kVoxel));
  const int along = static_cast<int>(std::round(half_length / kVoxel));
  Cloud::Ptr cloud(new Cloud);
  for (int i = 0; i < around; ++i)
    for (int j = -along; j <= along; ++j)
    {
      const double phi = 2.0 * kPi * i / around;
      const Vector3d p = centre + Vector3d(radius * std::cos(phi), j * kVoxel, radius * std::sin(phi));
      cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
    }
  return cloud;
}

ScanPlaneEstimator estimatorOn(const Cloud::Ptr& cloud, const ScanPlaneConfig& config = ScanPlaneConfig())
{
  ScanPlaneEstimator estimator(config);
  estimator.setInnerSurface(cloud);
  return estimator;
}

// Upper-hemisphere directions of the sphere, those the probe can see from the skin.
std::vector<Vector3d> upperSphereDirections(double max_polar = 60.0 * kDegree)
{
  std::vector<Vector3d> directions;
  for (double polar = 0.0; polar <= max_polar + 1e-9; polar += 15.0 * kDegree)
    for (double azimuth = 0.0; azimuth < 2.0 * kPi - 1e-9; azimuth += 45.0 * kDegree)
      directions.emplace_back(std::sin(polar) * std::cos(azimuth), std::sin(polar) * std::sin(azimuth),
                              std::cos(polar));
  return directions;
}

double maxSphereNormalError(const ScanPlaneEstimator& estimator)
{
  double worst = 0.0;
  for (const Vector3d& direction : upperSphereDirections())
  {
    const auto normal = estimator.innerNormal(kSphereCentre + kSphereRadius * direction, kViewpoint);
    EXPECT_TRUE(normal.has_value());
    if (normal)
      worst = std::max(worst, angleBetween(*normal, direction));
  }
  return worst;
}

}  // namespace

TEST(Config, DefaultsAreValid)
{
  EXPECT_NO_THROW(ScanPlaneConfig().validate());
  EXPECT_EQ(ScanPlaneConfig().reach(), ScanPlaneConfig().image_depth);
  EXPECT_NEAR(ScanPlaneConfig().max_tilt, 60.0 * kDegree, 1e-15);
  ScanPlaneConfig config;
  for (const double tilt : { 0.0, 80.0 * kDegree })
  {
    config.max_tilt = tilt;
    EXPECT_NO_THROW(config.validate());
  }
}

TEST(Config, RejectsOutOfRangeNamingTheParameter)
{
  auto expectRejected = [](ScanPlaneConfig config, const std::string& name) {
    try
    {
      config.validate();
      ADD_FAILURE() << name << " accepted";
    }
    catch (const std::invalid_argument& error)
    {
      EXPECT_EQ(std::string(error.what()).rfind(name + " must be in", 0), 0u) << error.what();
    }
  };
  ScanPlaneConfig config;
  config.k = 2;
  expectRejected(config, "k");
  config = ScanPlaneConfig();
  config.min_neighbours = config.k + 1;
  expectRejected(config, "min_neighbours");
  config = ScanPlaneConfig();
  config.search_radius = 0.0;
  expectRejected(config, "search_radius");
  config = ScanPlaneConfig();
  config.image_depth = std::nan("");
  expectRejected(config, "image_depth");
  config = ScanPlaneConfig();
  config.workspace_half_size = -0.05;
  expectRejected(config, "workspace_half_size");
  for (const double tilt : { -0.01, 81.0 * kDegree, std::nan("") })
  {
    config = ScanPlaneConfig();
    config.max_tilt = tilt;
    expectRejected(config, "max_tilt");
  }
  config = ScanPlaneConfig();
  config.max_queries = 0;
  expectRejected(config, "max_queries");
  config = ScanPlaneConfig();
  config.max_cloud_points = 10000001;
  expectRejected(config, "max_cloud_points");
  config = ScanPlaneConfig();
  config.cloud_queue_size = 0;
  expectRejected(config, "cloud_queue_size");
  config = ScanPlaneConfig();
  config.k = 1;
  EXPECT_THROW(ScanPlaneEstimator{ config }, std::invalid_argument);
}

TEST(InnerNormal, TiltedPlaneWithinTwoDegrees)
{
  const Vector3d normal = Vector3d(std::sin(25.0 * kDegree), 0.3, std::cos(25.0 * kDegree)).normalized();
  const Vector3d centre(0.01, -0.005, -0.13);
  const ScanPlaneEstimator estimator = estimatorOn(planeCloud(centre, normal, 0.02));
  for (double offset = -0.01; offset <= 0.01; offset += 0.005)
  {
    const Vector3d voxel = centre + offset * normal.unitOrthogonal() + 0.0005 * normal;
    const auto estimated = estimator.innerNormal(voxel, kViewpoint);
    ASSERT_TRUE(estimated.has_value());
    EXPECT_LT(angleBetween(*estimated, normal), 2.0 * kDegree);
  }
}

TEST(InnerNormal, SphereWithinTwoDegrees)
{
  EXPECT_LT(maxSphereNormalError(estimatorOn(sphereCloud(kSphereCentre, kSphereRadius))), 2.0 * kDegree);
}

TEST(InnerNormal, CylinderWithinTwoDegrees)
{
  const Vector3d axis_centre(0.0, 0.0, -0.13);
  const double radius = kCylinderRadius;
  const ScanPlaneEstimator estimator = estimatorOn(cylinderCloud(axis_centre, radius, 0.02));
  for (double phi = 20.0 * kDegree; phi <= 160.0 * kDegree; phi += 20.0 * kDegree)
  {
    const Vector3d radial(std::cos(phi), 0.0, std::sin(phi));
    const auto estimated = estimator.innerNormal(axis_centre + radius * radial + Vector3d(0, 0.003, 0), kViewpoint);
    ASSERT_TRUE(estimated.has_value());
    EXPECT_LT(angleBetween(*estimated, radial), 2.0 * kDegree) << "phi " << phi / kDegree;
  }
}

TEST(InnerNormal, NoisySurfacesWithinTenDegrees)
{
  const double sigma = 0.0002;  // m, Gaussian noise on every coordinate
  EXPECT_LT(maxSphereNormalError(estimatorOn(jitter(sphereCloud(kSphereCentre, kSphereRadius), sigma, 1))),
            10.0 * kDegree);

  const Vector3d normal = Vector3d(0.2, -0.1, 1.0).normalized();
  const Vector3d centre(0.0, 0.0, -0.13);
  const ScanPlaneEstimator plane = estimatorOn(jitter(planeCloud(centre, normal, 0.02), sigma, 2));
  const ScanPlaneEstimator cylinder = estimatorOn(jitter(cylinderCloud(centre, kCylinderRadius, 0.02), sigma, 3));
  for (double offset = -0.01; offset <= 0.01; offset += 0.0025)
  {
    const auto on_plane = plane.innerNormal(centre + offset * normal.unitOrthogonal(), kViewpoint);
    ASSERT_TRUE(on_plane.has_value());
    EXPECT_LT(angleBetween(*on_plane, normal), 10.0 * kDegree);
    const double phi = (90.0 + 6000.0 * offset) * kDegree;  // 30°…150° around the axis
    const Vector3d radial(std::cos(phi), 0.0, std::sin(phi));
    const Vector3d voxel = centre + kCylinderRadius * radial + Vector3d(0.0, offset, 0.0);
    const auto on_cylinder = cylinder.innerNormal(voxel, kViewpoint);
    ASSERT_TRUE(on_cylinder.has_value());
    EXPECT_LT(angleBetween(*on_cylinder, radial), 10.0 * kDegree);
  }
}

TEST(InnerNormal, PointsTowardsTheViewpoint)
{
  const ScanPlaneEstimator estimator = estimatorOn(planeCloud(Vector3d(0, 0, -0.13), Vector3d::UnitZ(), 0.02));
  const Vector3d voxel(0.004, 0.002, -0.13);
  for (const Vector3d& viewpoint :
       { Vector3d(0.0, 0.0, 0.0), Vector3d(0.03, -0.02, -0.3), Vector3d(0.0, 0.5, -0.1299) })
  {
    const auto normal = estimator.innerNormal(voxel, viewpoint);
    ASSERT_TRUE(normal.has_value());
    EXPECT_GT(normal->dot(viewpoint - voxel), 0.0);  // eq. 4.8
    EXPECT_NEAR(std::abs(normal->z()), 1.0, 1e-4);
  }
}

TEST(Estimate, SphereOnFlatSkinHitsTheNormalLine)
{
  const ScanPlaneEstimator estimator = estimatorOn(sphereCloud(kSphereCentre, kSphereRadius));
  for (const Vector3d& direction : upperSphereDirections(45.0 * kDegree))  // normal lines inside the image
  {
    const Vector3d voxel = kSphereCentre + kSphereRadius * direction;
    const ScanPlane plane = estimator.estimate(voxel, kViewpoint);
    ASSERT_TRUE(plane.valid) << plane.reason;
    EXPECT_TRUE(plane.reason.empty());
    EXPECT_NEAR(plane.skin_point.z(), kSkin, kVoxel);
    EXPECT_LT(angleBetween(plane.skin_normal, Vector3d::UnitZ()), 1e-9);
    // P_s on the line from the voxel along the true normal, within one voxel.
    const Vector3d to_skin = plane.skin_point - voxel;
    EXPECT_LT((to_skin - to_skin.dot(direction) * direction).norm(), kVoxel);
    EXPECT_LT(angleToImagePlane(plane.probe_pose, plane.inner_normal), 2.0 * kDegree);
    EXPECT_LT(angleToImagePlane(plane.probe_pose, direction), 2.0 * kDegree);
    EXPECT_LT(angleBetween(to_skin, plane.inner_normal), 1e-6);  // the beam runs along −n_i
    EXPECT_LT(incidenceOf(plane), 1e-6);
    expectAimedAt(plane, voxel, ScanPlaneConfig());
  }
}

TEST(Estimate, ProbePoseIsARightHandedFrameAimedAtTheVoxel)
{
  // Cylinder near the workspace edge: some normal lines cross the skin inside the workspace,
  // others beyond its edge (eq. 4.9 then clips P_s to the edge).
  const ScanPlaneEstimator estimator = estimatorOn(cylinderCloud(Vector3d(0.01, 0.0, -0.14), 0.01, 0.02));
  const ScanPlaneConfig config;
  int on_normal_line = 0;
  for (double phi = 40.0 * kDegree; phi <= 140.0 * kDegree; phi += 20.0 * kDegree)
  {
    const Vector3d voxel = Vector3d(0.01, 0.004, -0.14) + 0.01 * Vector3d(std::cos(phi), 0.0, std::sin(phi));
    const ScanPlane plane = estimator.estimate(voxel, kViewpoint);
    ASSERT_TRUE(plane.valid) << plane.reason;
    expectAimedAt(plane, voxel, config);
    if (incidenceOf(plane) < 1e-6)
    {
      ++on_normal_line;
      EXPECT_LT(angleToImagePlane(plane.probe_pose, plane.inner_normal), 1e-6);
    }
    else
      EXPECT_NEAR(plane.skin_point.x(), 0.05, 1e-9) << "phi " << phi / kDegree;  // at the workspace edge
  }
  EXPECT_EQ(on_normal_line, 5);  // φ = 40° crosses the skin at x = 58 mm, beyond the edge
}

TEST(Estimate, SidewaysNormalTiltsToTheLimit)
{
  // Vertical wall facing +x: its normal never meets the skin (eq. 4.9 case). The best aim is the
  // largest tilt towards +x: incidence 90° − max_tilt.
  const Vector3d wall(-0.01, 0.0, -0.13);
  const Vector3d voxel = wall + Vector3d(0.0, 0.002, 0.0);
  const double depth = kSkin - voxel.z();
  for (const double max_tilt : { 60.0 * kDegree, 45.0 * kDegree, 0.0 })
  {
    ScanPlaneConfig config;
    config.max_tilt = max_tilt;
    const ScanPlaneEstimator estimator = estimatorOn(planeCloud(wall, Vector3d::UnitX(), 0.02), config);
    const ScanPlane plane = estimator.estimate(voxel, Vector3d(0.05, 0.0, 0.0));
    ASSERT_TRUE(plane.valid) << plane.reason;
    EXPECT_NEAR(plane.inner_normal.x(), 1.0, 1e-4);
    EXPECT_NEAR(plane.skin_point.z(), kSkin, 1e-12);
    EXPECT_NEAR(tiltOf(plane), max_tilt, 1.0 * kDegree);
    EXPECT_NEAR(incidenceOf(plane), 90.0 * kDegree - max_tilt, 2.0 * kDegree);
    EXPECT_NEAR(plane.skin_point.x() - voxel.x(), depth * std::tan(max_tilt), 1e-4);
    EXPECT_NEAR(plane.skin_point.y(), voxel.y(), 1e-4);
    expectAimedAt(plane, voxel, config);
  }
  ScanPlaneConfig upright;
  upright.max_tilt = 0.0;
  const ScanPlane plane = estimatorOn(planeCloud(wall, Vector3d::UnitX(), 0.02), upright)
                              .estimate(voxel, Vector3d(0.05, 0.0, 0.0));
  ASSERT_TRUE(plane.valid) << plane.reason;
  EXPECT_LT((plane.probe_pose.linear().col(2) - Vector3d::UnitZ()).norm(), 1e-9);
  EXPECT_NEAR(incidenceOf(plane), 90.0 * kDegree, 0.5 * kDegree);
  EXPECT_LT(angleToImagePlane(plane.probe_pose, plane.inner_normal), 1e-6);  // upright: the image holds n_i
}

TEST(Estimate, SidewaysNormalOnAFlatSkinCloudMatchesTheFlatSkin)
{
  // The coarse-then-fine search over a skin cloud finds the same contact as the flat skin, to
  // within the skin spacing, also when only the point straight above is admissible (max_tilt 0).
  const Vector3d wall(-0.01, 0.0, -0.13);
  const Vector3d voxel = wall + Vector3d(0.0, -0.003, 0.004);
  const Vector3d viewpoint(0.05, 0.0, 0.0);
  for (const double max_tilt : { 60.0 * kDegree, 0.0 })
  {
    ScanPlaneConfig config;
    config.max_tilt = max_tilt;
    ScanPlaneEstimator estimator = estimatorOn(planeCloud(wall, Vector3d::UnitX(), 0.02), config);
    const ScanPlane flat = estimator.estimate(voxel, viewpoint);
    estimator.setSkinSurface(planeCloud(Vector3d(0.0, 0.0, kSkin), Vector3d::UnitZ(), 0.06, 0.001));
    const ScanPlane cloud = estimator.estimate(voxel, viewpoint);
    ASSERT_TRUE(flat.valid) << flat.reason;
    ASSERT_TRUE(cloud.valid) << cloud.reason;
    EXPECT_LT((cloud.skin_point - flat.skin_point).norm(), kVoxel);
    EXPECT_LT(angleBetween(cloud.skin_normal, Vector3d::UnitZ()), 0.1 * kDegree);
    EXPECT_NEAR(tiltOf(cloud), max_tilt, 1.0 * kDegree);
    expectAimedAt(cloud, voxel, config);
  }
}

TEST(Estimate, TiltedNormalBeyondTheWorkspaceEdgeStaysInside)
{
  // Plane tilted 30° towards +x near the workspace edge: its normal line leaves the workspace.
  const Vector3d normal(std::sin(30.0 * kDegree), 0.0, std::cos(30.0 * kDegree));
  const Vector3d voxel(0.045, 0.0, -0.13);
  const ScanPlaneEstimator estimator = estimatorOn(planeCloud(voxel, normal, 0.015));
  const ScanPlane plane = estimator.estimate(voxel, kViewpoint);
  ASSERT_TRUE(plane.valid) << plane.reason;
  EXPECT_NEAR(plane.skin_point.x(), 0.05, 1e-9);
  EXPECT_NEAR(plane.skin_point.y(), 0.0, ScanPlaneConfig().flat_skin_spacing);
  // The normal line would cross at x = 62 mm; from the edge the beam is 30° − atan(5/30) ≈ 20.5° off.
  EXPECT_NEAR(incidenceOf(plane), 30.0 * kDegree - std::atan2(0.05 - voxel.x(), kSkin - voxel.z()), 0.5 * kDegree);
  expectAimedAt(plane, voxel, ScanPlaneConfig());
}

TEST(Estimate, SkinCloudSphereOnTheSurfaceAndNormalLine)
{
  // Dome-shaped skin: sphere of radius 0.2 m whose top is at the default skin height.
  const Vector3d dome_centre(0.0, 0.0, kSkin - 0.2);
  Cloud::Ptr skin(new Cloud);
  for (double x = -0.08; x <= 0.08 + 1e-9; x += 0.001)
    for (double y = -0.08; y <= 0.08 + 1e-9; y += 0.001)
      skin->push_back(pcl::PointXYZ(x, y, dome_centre.z() + std::sqrt(0.04 - x * x - y * y)));
  ScanPlaneEstimator estimator = estimatorOn(sphereCloud(kSphereCentre, kSphereRadius));
  estimator.setSkinSurface(skin);
  ASSERT_TRUE(estimator.hasSkinCloud());
  for (const Vector3d& direction : upperSphereDirections(45.0 * kDegree))
  {
    const Vector3d voxel = kSphereCentre + kSphereRadius * direction;
    const ScanPlane plane = estimator.estimate(voxel, kViewpoint);
    ASSERT_TRUE(plane.valid) << plane.reason;
    EXPECT_NEAR((plane.skin_point - dome_centre).norm(), 0.2, kVoxel);
    const Vector3d outward = (plane.skin_point - dome_centre).normalized();
    EXPECT_LT(angleBetween(plane.skin_normal, outward), 2.0 * kDegree);
    const Vector3d to_skin = plane.skin_point - voxel;
    EXPECT_LT((to_skin - to_skin.dot(direction) * direction).norm(), kVoxel);
    EXPECT_LT(angleToImagePlane(plane.probe_pose, plane.inner_normal), 2.0 * kDegree);
    EXPECT_LT(incidenceOf(plane), 2.0 * kDegree);
    expectAimedAt(plane, voxel, ScanPlaneConfig());
  }
  estimator.useFlatSkin();
  EXPECT_FALSE(estimator.hasSkinCloud());
  EXPECT_NEAR(estimator.estimate(kSphereCentre + kSphereRadius * Vector3d::UnitZ(), kViewpoint).skin_point.z(),
              kSkin, 1e-9);
}

TEST(Estimate, TiltedSkinCloudNormalPointsUp)
{
  const Vector3d skin_normal = Vector3d(-0.2, 0.0, 1.0).normalized();
  Cloud::Ptr skin = planeCloud(Vector3d(0.0, 0.0, kSkin), skin_normal, 0.06);
  ScanPlaneEstimator estimator = estimatorOn(planeCloud(Vector3d(0, 0, -0.13), Vector3d::UnitZ(), 0.02));
  estimator.setSkinSurface(skin);
  const ScanPlane plane = estimator.estimate(Vector3d(0.0, 0.0, -0.13), kViewpoint);
  ASSERT_TRUE(plane.valid) << plane.reason;
  EXPECT_LT(angleBetween(plane.skin_normal, skin_normal), 1.0 * kDegree);
  EXPECT_NEAR((plane.skin_point - Vector3d(0.0, 0.0, kSkin)).dot(skin_normal), 0.0, 1e-4);
  EXPECT_NEAR(plane.skin_point.x(), 0.0, 1e-4);  // vertical normal line
  expectAimedAt(plane, Vector3d(0.0, 0.0, -0.13), ScanPlaneConfig());
  EXPECT_THROW(estimator.setSkinSurface(Cloud::Ptr(new Cloud)), std::invalid_argument);
}

TEST(Reasons, TooFewNeighbours)
{
  const ScanPlaneEstimator estimator = estimatorOn(sphereCloud(kSphereCentre, kSphereRadius));
  const ScanPlane far_away = estimator.estimate(kSphereCentre + Vector3d(0.0, 0.0, 0.04), kViewpoint);
  EXPECT_FALSE(far_away.valid);
  EXPECT_EQ(far_away.reason, reason::kTooFewNeighbours);
  const ScanPlane empty = ScanPlaneEstimator(ScanPlaneConfig()).estimate(kSphereCentre, kViewpoint);
  EXPECT_EQ(empty.reason, reason::kTooFewNeighbours);
}

TEST(Reasons, NoSkinPointWithinReach)
{
  // Horizontal surfaces deeper than the image below the skin: 0.2 m, and just past image_depth.
  for (const double depth : { 0.2, ScanPlaneConfig().image_depth + 0.001 })
  {
    const Vector3d deep(0.0, 0.0, kSkin - depth);
    const ScanPlane plane = estimatorOn(planeCloud(deep, Vector3d::UnitZ(), 0.02)).estimate(deep, kViewpoint);
    EXPECT_FALSE(plane.valid);
    EXPECT_EQ(plane.reason, reason::kNoSkinPointWithinReach);
    EXPECT_NEAR(plane.inner_normal.z(), 1.0, 1e-4);  // the normal is still reported
  }
  // Just within the image depth straight below: valid.
  const Vector3d deepest(0.0, 0.0, kSkin - ScanPlaneConfig().image_depth + 0.001);
  EXPECT_TRUE(estimatorOn(planeCloud(deepest, Vector3d::UnitZ(), 0.02)).estimate(deepest, kViewpoint).valid);
}

TEST(Reasons, OutsideWorkspace)
{
  const Vector3d beside(0.2, 0.0, -0.12);
  const ScanPlane plane = estimatorOn(planeCloud(beside, Vector3d::UnitZ(), 0.02)).estimate(beside, kViewpoint);
  EXPECT_FALSE(plane.valid);
  EXPECT_EQ(plane.reason, reason::kOutsideWorkspace);
}

TEST(Reasons, TiltBeyondLimit)
{
  // Above the skin: no probe on the skin can aim up at it.
  const Vector3d above(0.0, 0.0, kSkin + 0.01);
  const ScanPlane outside = estimatorOn(planeCloud(above, Vector3d::UnitZ(), 0.02)).estimate(above, kViewpoint);
  EXPECT_FALSE(outside.valid);
  EXPECT_EQ(outside.reason, reason::kTiltBeyondLimit);
  // 40 mm beside the workspace and 20 mm deep: skin within reach inside the workspace, but the
  // nearest of it is atan(40/20) = 63° from vertical, beyond 60°; with 70° allowed, valid.
  const Vector3d beside(0.09, 0.0, kSkin - 0.02);
  const Cloud::Ptr patch = planeCloud(beside, Vector3d::UnitZ(), 0.02);
  const ScanPlane steep = estimatorOn(patch).estimate(beside, kViewpoint);
  EXPECT_FALSE(steep.valid);
  EXPECT_EQ(steep.reason, reason::kTiltBeyondLimit);
  ScanPlaneConfig config;
  config.max_tilt = 70.0 * kDegree;
  const ScanPlane allowed = estimatorOn(patch, config).estimate(beside, kViewpoint);
  ASSERT_TRUE(allowed.valid) << allowed.reason;
  EXPECT_NEAR(allowed.skin_point.x(), 0.05, 1e-9);
  expectAimedAt(allowed, beside, config);
  // The same with a skin cloud.
  ScanPlaneEstimator on_cloud = estimatorOn(patch);
  on_cloud.setSkinSurface(planeCloud(Vector3d(0.0, 0.0, kSkin), Vector3d::UnitZ(), 0.06, 0.001));
  EXPECT_EQ(on_cloud.estimate(beside, kViewpoint).reason, reason::kTiltBeyondLimit);
}

TEST(ProbePose, VoxelStraightBelowUsesTheInnerNormal)
{
  const Vector3d normal = Vector3d(0.0, 0.3, 1.0).normalized();
  const Eigen::Isometry3d pose = freehand_us_guide::probePose(Vector3d(0, 0, kSkin), Vector3d::UnitZ(),
                                                             Vector3d(0, 0, -0.13), normal);
  EXPECT_LT(angleToImagePlane(pose, normal), 1e-9);
  const Eigen::Isometry3d any = freehand_us_guide::probePose(Vector3d(0, 0, kSkin), Vector3d::UnitZ(),
                                                            Vector3d(0, 0, -0.13), Vector3d::UnitZ());
  EXPECT_NEAR(any.linear().determinant(), 1.0, 1e-9);
  EXPECT_LT((any.linear().col(2) - Vector3d::UnitZ()).norm(), 1e-12);
}

TEST(ProbePose, TiltedAboutTheContactLine)
{
  // Skin tilted 20° about y, voxel 30 mm below and 10 mm to the side of the contact.
  const Vector3d skin_normal(std::sin(20.0 * kDegree), 0.0, std::cos(20.0 * kDegree));
  const Vector3d skin_point(0.01, 0.0, kSkin), voxel(0.0, 0.01, -0.13);
  const Eigen::Isometry3d pose =
      freehand_us_guide::probePose(skin_point, skin_normal, voxel, Vector3d(0.0, 1.0, 0.0));
  const Eigen::Matrix3d rotation = pose.linear();
  EXPECT_LT((rotation.transpose() * rotation - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  EXPECT_NEAR(rotation.determinant(), 1.0, 1e-12);
  EXPECT_NEAR(rotation.col(0).dot(skin_normal), 0.0, 1e-12);
  EXPECT_LT((rotation.col(2) - (skin_point - voxel).normalized()).norm(), 1e-12);
  EXPECT_LT((pose.inverse() * voxel - Vector3d(0.0, 0.0, -(skin_point - voxel).norm())).norm(), 1e-12);
  // Tilted about x only: n_s lies in the probe's y–z plane, y·n_s = sin(tilt).
  const double tilt = angleBetween(rotation.col(2), skin_normal);
  EXPECT_GT(tilt, 10.0 * kDegree);
  EXPECT_NEAR(rotation.col(1).dot(skin_normal), std::sin(tilt), 1e-12);
}

// --- Bad input ------------------------------------------------------------------------------

namespace
{
constexpr std::size_t kMaxPoints = 1000000;
constexpr std::uint8_t kFloat64 = 8;  // sensor_msgs/PointField FLOAT64

bool hostBigEndian()
{
  const std::uint16_t one = 1;
  unsigned char first = 0;
  std::memcpy(&first, &one, 1);
  return first == 0;
}

// A PointCloud2 as a test builds it: the layout and the bytes it views (the view is refreshed
// by layout(), so that a test may change data after building).
struct RawCloud
{
  CloudLayout header;
  std::vector<std::uint8_t> data;

  CloudLayout layout() const
  {
    CloudLayout view = header;
    view.data = data.empty() ? nullptr : data.data();
    view.data_size = data.size();
    return view;
  }
};

// Organised width × height cloud of the given points (row-major), fields z, x, y at offsets 8, 0, 4
// of a 16-byte point (4 bytes of padding) and row_padding bytes after every row.
RawCloud rawCloud(const std::vector<Vector3d>& points, std::uint32_t width, std::uint32_t row_padding = 0)
{
  RawCloud cloud;
  cloud.header.width = width;
  cloud.header.height = width ? static_cast<std::uint32_t>(points.size() / width) : 0;
  cloud.header.point_step = 16;
  cloud.header.row_step = width * 16 + row_padding;
  cloud.header.is_bigendian = hostBigEndian();
  cloud.header.fields = { { "z", 8, kFloat32, 1 }, { "x", 0, kFloat32, 1 }, { "y", 4, kFloat32, 1 } };
  cloud.data.assign(std::size_t{ cloud.header.height } * cloud.header.row_step, 0xAB);
  for (std::size_t i = 0; i < points.size(); ++i)
  {
    const std::size_t base = (i / width) * cloud.header.row_step + (i % width) * 16;
    const float xyz[3] = { static_cast<float>(points[i].x()), static_cast<float>(points[i].y()),
                           static_cast<float>(points[i].z()) };
    std::memcpy(&cloud.data[base], xyz, sizeof(xyz));
  }
  return cloud;
}

std::vector<Vector3d> gridPoints(int count)
{
  std::vector<Vector3d> points;
  for (int i = 0; i < count; ++i)
    points.emplace_back(0.001 * i, -0.002 * i, -0.1 - 0.0005 * i);
  return points;
}

CloudProblem problemOf(const RawCloud& cloud, std::size_t max_points = kMaxPoints)
{
  return freehand_us_guide::readCloud(cloud.layout(), max_points).problem;
}

CloudField* field(RawCloud& cloud, const std::string& name)
{
  for (auto& f : cloud.header.fields)
    if (f.name == name)
      return &f;
  return nullptr;
}
}  // namespace

TEST(ReadCloud, OrganisedPaddedCloudIsReadPointForPoint)
{
  const std::vector<Vector3d> points = gridPoints(12);
  const RawCloud cloud = rawCloud(points, 4, 8);  // 4 × 3, 8 bytes of padding per row
  const CloudReading reading = freehand_us_guide::readCloud(cloud.layout(), kMaxPoints);
  ASSERT_EQ(reading.problem, CloudProblem::kNone) << reading.detail;
  ASSERT_EQ(reading.cloud->size(), points.size());
  EXPECT_EQ(reading.non_finite, 0u);
  for (std::size_t i = 0; i < points.size(); ++i)
    EXPECT_LT(((*reading.cloud)[i].getVector3fMap().cast<double>() - points[i]).norm(), 1e-7) << i;
}

TEST(ReadCloud, NonFinitePointsAreDroppedAndCounted)
{
  std::vector<Vector3d> points = gridPoints(10);
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  points[2].x() = nan;
  points[5].z() = -inf;
  points[9].y() = inf;
  const CloudReading reading = freehand_us_guide::readCloud(rawCloud(points, 5).layout(), kMaxPoints);
  ASSERT_EQ(reading.problem, CloudProblem::kNone) << reading.detail;
  EXPECT_EQ(reading.non_finite, 3u);
  EXPECT_EQ(reading.cloud->size(), 7u);
  EXPECT_NEAR((*reading.cloud)[2].x, points[3].x(), 1e-7);  // the one after the dropped point
  // All of them non-finite: nothing to use, refused.
  std::vector<Vector3d> all_nan(6, Vector3d(nan, 0.0, 0.0));
  EXPECT_EQ(problemOf(rawCloud(all_nan, 3)), CloudProblem::kNoFinitePoints);
}

TEST(ReadCloud, EmptyCloudsNeedNoFieldsButConsistentSizes)
{
  RawCloud empty;  // a default PointCloud2: no points, no fields, no data
  const CloudReading reading = freehand_us_guide::readCloud(empty.layout(), kMaxPoints);
  EXPECT_EQ(reading.problem, CloudProblem::kNone);
  ASSERT_TRUE(reading.cloud);
  EXPECT_TRUE(reading.cloud->empty());
  RawCloud no_points = rawCloud({}, 0);
  no_points.header.height = 1;  // create_cloud_xyz32 of nothing: height 1, width 0
  EXPECT_EQ(problemOf(no_points), CloudProblem::kNone);
  no_points.data.push_back(0);
  EXPECT_EQ(problemOf(no_points), CloudProblem::kBadDataSize);
}

TEST(ReadCloud, EachProblemIsNamed)
{
  const std::vector<Vector3d> points = gridPoints(8);
  const RawCloud good = rawCloud(points, 4);
  ASSERT_EQ(problemOf(good), CloudProblem::kNone);

  RawCloud cloud = good;  // the crash of issue 17: width·point_step far beyond the data
  cloud.header.width = 100000;
  cloud.header.row_step = 100000 * 16;
  EXPECT_EQ(problemOf(cloud), CloudProblem::kBadDataSize);
  cloud = good;
  cloud.data.pop_back();
  EXPECT_EQ(problemOf(cloud), CloudProblem::kBadDataSize);
  cloud = good;
  cloud.data.push_back(0);
  EXPECT_EQ(problemOf(cloud), CloudProblem::kBadDataSize);
  cloud = good;  // height·row_step = 2^32 wraps to 0 in 32 bits; the data (empty) must not pass
  cloud.header.height = 65536;
  cloud.header.width = 4096;
  cloud.header.row_step = 65536;
  cloud.data.clear();
  EXPECT_EQ(problemOf(cloud, std::numeric_limits<std::size_t>::max()), CloudProblem::kBadDataSize);

  cloud = good;
  cloud.header.row_step = 4 * 16 - 1;
  EXPECT_EQ(problemOf(cloud), CloudProblem::kBadRowStep);

  cloud = good;
  cloud.header.width = 2000000;
  EXPECT_EQ(problemOf(cloud), CloudProblem::kTooLarge);
  cloud.header.width = cloud.header.height = std::numeric_limits<std::uint32_t>::max();  // 2^64 - 2^33 + 1
  EXPECT_EQ(problemOf(cloud), CloudProblem::kTooLarge);
  EXPECT_EQ(problemOf(good, 7), CloudProblem::kTooLarge);
  EXPECT_EQ(problemOf(good, 8), CloudProblem::kNone);

  cloud = good;
  cloud.header.is_bigendian = !hostBigEndian();
  EXPECT_EQ(problemOf(cloud), CloudProblem::kBadEndianness);

  for (const char* name : { "x", "y", "z" })
  {
    cloud = good;
    field(cloud, name)->name = "intensity";
    EXPECT_EQ(problemOf(cloud), CloudProblem::kMissingField) << name;
    cloud = good;
    cloud.header.fields.push_back(*field(cloud, name));
    EXPECT_EQ(problemOf(cloud), CloudProblem::kDuplicateField) << name;
    cloud = good;
    field(cloud, name)->datatype = kFloat64;
    EXPECT_EQ(problemOf(cloud), CloudProblem::kBadFieldType) << name;
    for (const std::uint32_t count : { 0u, 2u })
    {
      cloud = good;
      field(cloud, name)->count = count;
      EXPECT_EQ(problemOf(cloud), CloudProblem::kBadFieldType) << name << " count " << count;
    }
    for (const std::uint32_t offset : { 13u, 16u, std::numeric_limits<std::uint32_t>::max() })
    {
      cloud = good;
      field(cloud, name)->offset = offset;
      EXPECT_EQ(problemOf(cloud), CloudProblem::kBadFieldOffset) << name << " offset " << offset;
    }
  }
  cloud = good;  // offset + 4 = point_step is the last legal place
  field(cloud, "z")->offset = 12;
  EXPECT_EQ(problemOf(cloud), CloudProblem::kNone);
  cloud = good;  // point_step 0: every point at the same place; no field fits
  cloud.header.point_step = 0;
  EXPECT_EQ(problemOf(cloud), CloudProblem::kBadFieldOffset);

  std::vector<Vector3d> far = points;
  far[3].y() = 1.5 * freehand_us_guide::kMaxCoordinate;
  EXPECT_EQ(problemOf(rawCloud(far, 4)), CloudProblem::kOutOfRange);
  far[3].y() = -freehand_us_guide::kMaxCoordinate;  // the limit itself is allowed
  EXPECT_EQ(problemOf(rawCloud(far, 4)), CloudProblem::kNone);
}

TEST(ReadCloud, ProblemNamesAreDistinctSnakeCase)
{
  std::set<std::string> names;
  for (int problem = 0; problem < static_cast<int>(CloudProblem::kCount); ++problem)
  {
    const std::string name = freehand_us_guide::cloudProblemName(static_cast<CloudProblem>(problem));
    EXPECT_EQ(name.find_first_not_of("abcdefghijklmnopqrstuvwxyz_"), std::string::npos) << name;
    names.insert(name);
  }
  EXPECT_EQ(names.size(), static_cast<std::size_t>(CloudProblem::kCount));
  EXPECT_STREQ(freehand_us_guide::cloudProblemName(CloudProblem::kBadRowStep), "bad_row_step");
}

// Random layouts over random bytes: whatever is accepted is consistent and fully finite, and
// reading never goes past the data (the vector is sized exactly, so an overread would be
// heap garbage at best; run under valgrind or ASan to see it fault).
TEST(ReadCloud, RandomLayoutsAreRefusedOrReadConsistently)
{
  std::mt19937 generator(17);
  std::uniform_int_distribution<int> small(0, 40);
  std::uniform_int_distribution<int> byte(0, 255);
  int accepted = 0, refused = 0;
  for (int trial = 0; trial < 20000; ++trial)
  {
    RawCloud cloud;
    cloud.header.width = static_cast<std::uint32_t>(small(generator));
    cloud.header.height = static_cast<std::uint32_t>(small(generator) % 4);
    cloud.header.point_step = static_cast<std::uint32_t>(small(generator));
    const int slack = small(generator) % 3 - 1;  // row_step one short, exact or one long
    cloud.header.row_step =
        static_cast<std::uint32_t>(std::max(0, static_cast<int>(cloud.header.width * cloud.header.point_step) + slack));
    cloud.header.is_bigendian = (trial % 50 == 0) != hostBigEndian();
    for (const char* name : { "x", "y", "z" })
      if (small(generator) > 1)
        cloud.header.fields.push_back({ name, static_cast<std::uint32_t>(small(generator) % 24),
                                        static_cast<std::uint8_t>(small(generator) > 2 ? kFloat32 : 8),
                                        static_cast<std::uint32_t>(small(generator) > 1 ? 1 : 2) });
    std::size_t size = std::size_t{ cloud.header.height } * cloud.header.row_step;
    if (trial % 3 == 0)
      size = static_cast<std::size_t>(std::max(0, static_cast<int>(size) + small(generator) - 20));
    cloud.data.resize(size);
    for (auto& b : cloud.data)
      b = static_cast<std::uint8_t>(byte(generator));
    const CloudReading reading = freehand_us_guide::readCloud(cloud.layout(), 100);
    if (reading.problem != CloudProblem::kNone)
    {
      ++refused;
      EXPECT_FALSE(reading.detail.empty());
      continue;
    }
    ++accepted;
    const std::size_t points = std::size_t{ cloud.header.width } * cloud.header.height;
    EXPECT_EQ(cloud.data.size(), std::size_t{ cloud.header.height } * cloud.header.row_step);
    EXPECT_EQ(reading.cloud->size() + reading.non_finite, points);
    for (const auto& point : *reading.cloud)
      EXPECT_LE(point.getVector3fMap().cwiseAbs().maxCoeff(), freehand_us_guide::kMaxCoordinate);
  }
  EXPECT_GT(accepted, 500);  // both outcomes are exercised
  EXPECT_GT(refused, 5000);
}

TEST(Reasons, NonFiniteOrFarQueriesAreRefusedOneByOne)
{
  const ScanPlaneEstimator estimator = estimatorOn(sphereCloud(kSphereCentre, kSphereRadius));
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  const Vector3d top = kSphereCentre + Vector3d(0.0, 0.0, kSphereRadius);
  const std::vector<ScanPlane> planes =
      estimator.estimate({ top, Vector3d(nan, 0.0, -0.13), Vector3d(0.0, -inf, -0.13), Vector3d(0.0, 0.0, 2e3), top },
                         kViewpoint);
  ASSERT_EQ(planes.size(), 5u);
  EXPECT_TRUE(planes[0].valid) << planes[0].reason;
  EXPECT_EQ(planes[1].reason, reason::kNonFiniteVoxel);
  EXPECT_EQ(planes[2].reason, reason::kNonFiniteVoxel);
  EXPECT_EQ(planes[3].reason, reason::kVoxelOutOfRange);
  EXPECT_TRUE(planes[4].valid) << planes[4].reason;  // the bad ones left nothing behind
  EXPECT_LT((planes[4].skin_point - planes[0].skin_point).norm(), 1e-12);
  for (int i = 1; i < 4; ++i)
  {
    EXPECT_FALSE(planes[i].valid);
    EXPECT_EQ(planes[i].inner_normal, Vector3d::Zero());
  }
  for (const Vector3d& viewpoint : { Vector3d(nan, 0.0, 0.0), Vector3d(0.0, 0.0, inf) })
  {
    const ScanPlane plane = estimator.estimate(top, viewpoint);
    EXPECT_FALSE(plane.valid);
    EXPECT_EQ(plane.reason, reason::kNonFiniteViewpoint);
  }
}

int main(int argc, char** argv)
{
  testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
