// Benchmark of the scan-plane estimator: a 20,000-point inner surface and 1,000 blurred voxels.
// Prints a few readable lines, then one JSON object as the last line.
// Usage: bench_scan_plane [--repeats N]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "freehand_us_guide/scan_plane_estimator.h"

using freehand_us_guide::Cloud;
using freehand_us_guide::ScanPlaneConfig;
using freehand_us_guide::ScanPlaneEstimator;
using Eigen::Vector3d;

namespace
{
constexpr double kPi = 3.14159265358979323846;
constexpr int kInnerPoints = 20000;
constexpr int kQueries = 1000;
constexpr double kNoise = 0.0002;  // m, Gaussian noise on the inner surface
const Vector3d kViewpoint(0.0, 0.0, 0.0);

// Point on a Fibonacci sphere: index i of count, unit length.
Vector3d fibonacci(int i, int count)
{
  const double golden = kPi * (3.0 - std::sqrt(5.0));
  const double z = 1.0 - 2.0 * (i + 0.5) / count;
  const double r = std::sqrt(1.0 - z * z);
  return Vector3d(r * std::cos(golden * i), r * std::sin(golden * i), z);
}

struct Sphere
{
  Vector3d centre;
  double radius;
};

// Four spherical inclusions of radius 18 mm, 5,000 points each (about 0.9 mm spacing).
const std::vector<Sphere> kInclusions = { { Vector3d(-0.025, -0.025, -0.13), 0.018 },
                                          { Vector3d(0.025, -0.025, -0.14), 0.018 },
                                          { Vector3d(-0.025, 0.025, -0.15), 0.018 },
                                          { Vector3d(0.025, 0.025, -0.13), 0.018 } };

Cloud::Ptr sphereCloud(const Sphere& sphere, int count, double noise, std::mt19937& generator)
{
  std::normal_distribution<double> jitter(0.0, noise);
  Cloud::Ptr cloud(new Cloud);
  for (int i = 0; i < count; ++i)
  {
    Vector3d p = sphere.centre + sphere.radius * fibonacci(i, count);
    if (noise > 0.0)
      p += Vector3d(jitter(generator), jitter(generator), jitter(generator));
    cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  }
  return cloud;
}

double medianMs(int repeats, const std::function<void()>& run)
{
  std::vector<double> times;
  for (int r = 0; r < repeats; ++r)
  {
    const auto start = std::chrono::steady_clock::now();
    run();
    times.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  }
  std::sort(times.begin(), times.end());
  return times[times.size() / 2];
}

// Largest and median normal error (degrees) on the upper 60° of a sphere sampled at 2 mm.
std::pair<double, double> sphereNormalError(double radius, double noise, std::mt19937& generator)
{
  const Sphere sphere{ Vector3d(0.0, 0.0, -0.13), radius };
  const int count = static_cast<int>(4.0 * kPi * radius * radius / (0.002 * 0.002));
  ScanPlaneEstimator estimator{ ScanPlaneConfig() };
  estimator.setInnerSurface(sphereCloud(sphere, count, noise, generator));
  std::vector<double> errors;
  for (double polar = 0.0; polar <= 60.0; polar += 5.0)
    for (double azimuth = 0.0; azimuth < 360.0; azimuth += 15.0)
    {
      const double p = polar * kPi / 180.0, a = azimuth * kPi / 180.0;
      const Vector3d direction(std::sin(p) * std::cos(a), std::sin(p) * std::sin(a), std::cos(p));
      const auto normal = estimator.innerNormal(sphere.centre + radius * direction, kViewpoint);
      errors.push_back(normal ? std::acos(std::min(1.0, normal->dot(direction))) * 180.0 / kPi : 180.0);
    }
  std::sort(errors.begin(), errors.end());
  return { errors.back(), errors[errors.size() / 2] };
}

}  // namespace

int main(int argc, char** argv)
{
  int repeats = 21;
  for (int i = 1; i < argc; ++i)
  {
    if (std::strcmp(argv[i], "--repeats") == 0 && i + 1 < argc)
      repeats = std::max(1, std::atoi(argv[++i]));
    else
    {
      std::fprintf(stderr, "usage: %s [--repeats N]\n", argv[0]);
      return 2;
    }
  }

  std::mt19937 generator(7);
  Cloud::Ptr inner(new Cloud);
  for (const Sphere& sphere : kInclusions)
    *inner += *sphereCloud(sphere, kInnerPoints / static_cast<int>(kInclusions.size()), kNoise, generator);

  // Blurred voxels: random points within 1 mm of the upper half of a random inclusion.
  std::uniform_int_distribution<int> which(0, static_cast<int>(kInclusions.size()) - 1);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<Vector3d> voxels;
  for (int q = 0; q < kQueries; ++q)
  {
    const Sphere& sphere = kInclusions[which(generator)];
    const double polar = std::acos(unit(generator)), azimuth = 2.0 * kPi * unit(generator);
    const Vector3d direction(std::sin(polar) * std::cos(azimuth), std::sin(polar) * std::sin(azimuth), std::cos(polar));
    voxels.push_back(sphere.centre + (sphere.radius + 0.002 * (unit(generator) - 0.5)) * direction);
  }

  Cloud::Ptr skin(new Cloud);  // dome skin: sphere of radius 0.2 m, top at z = −0.10, 1 mm grid
  for (double x = -0.08; x <= 0.08 + 1e-9; x += 0.001)
    for (double y = -0.08; y <= 0.08 + 1e-9; y += 0.001)
      skin->push_back(pcl::PointXYZ(x, y, -0.30 + std::sqrt(0.04 - x * x - y * y)));

  ScanPlaneEstimator estimator{ ScanPlaneConfig() };
  const double build_ms = medianMs(repeats, [&] { estimator.setInnerSurface(inner); });
  int with_normal = 0;
  const double normals_ms = medianMs(repeats, [&] {
    with_normal = 0;
    for (const auto& voxel : voxels)
      with_normal += estimator.innerNormal(voxel, kViewpoint).has_value();
  });
  int valid_flat = 0;
  const double flat_ms = medianMs(repeats, [&] {
    valid_flat = 0;
    for (const auto& plane : estimator.estimate(voxels, kViewpoint))
      valid_flat += plane.valid;
  });
  int on_normal_line = 0;  // contacts where the normal line meets the skin; the rest come from eq. 4.9
  for (std::size_t q = 0; q < voxels.size(); ++q)
  {
    const auto plane = estimator.estimate(voxels[q], kViewpoint);
    on_normal_line += plane.valid && (plane.skin_point - voxels[q]).normalized().dot(plane.inner_normal) > 1.0 - 1e-9;
  }
  const double skin_setup_ms = medianMs(std::max(1, repeats / 4), [&] { estimator.setSkinSurface(skin); });
  int valid_skin = 0;
  const double skin_ms = medianMs(repeats, [&] {
    valid_skin = 0;
    for (const auto& plane : estimator.estimate(voxels, kViewpoint))
      valid_skin += plane.valid;
  });

  std::ostringstream accuracy;
  for (const double radius : { 0.010, 0.015, 0.020, 0.025 })
  {
    const auto clean = sphereNormalError(radius, 0.0, generator);
    const auto noisy = sphereNormalError(radius, kNoise, generator);
    std::printf("sphere r=%2.0f mm, 2 mm spacing: normal error max %.2f° median %.2f° "
                "(0.2 mm noise: max %.2f° median %.2f°)\n",
                radius * 1e3, clean.first, clean.second, noisy.first, noisy.second);
    accuracy << (accuracy.tellp() > 0 ? ", " : "") << "\"r" << std::lround(radius * 1e3) << "mm\": {\"max\": "
             << clean.first << ", \"median\": " << clean.second << ", \"max_noisy\": " << noisy.first
             << ", \"median_noisy\": " << noisy.second << "}";
  }

  std::printf("inner cloud %zu points, %d queries, %d repeats (median)\n", inner->size(), kQueries, repeats);
  std::printf("k-d tree build %.2f ms; normals %.2f ms (%d with a normal)\n", build_ms, normals_ms, with_normal);
  std::printf("full estimate, flat skin %.2f ms (%d valid, %d on the normal line)\n", flat_ms, valid_flat,
              on_normal_line);
  std::printf("skin cloud of %zu points: setup %.1f ms, full estimate %.2f ms (%d valid)\n", skin->size(),
              skin_setup_ms, skin_ms, valid_skin);
  std::ostringstream json;
  json << "{\"normals_ms_20k_1000q\": " << normals_ms << ", \"kdtree_build_ms_20k\": " << build_ms
       << ", \"estimate_flat_skin_ms_20k_1000q\": " << flat_ms << ", \"estimate_skin_cloud_ms_20k_1000q\": " << skin_ms
       << ", \"skin_cloud_setup_ms\": " << skin_setup_ms << ", \"skin_cloud_points\": " << skin->size()
       << ", \"valid_flat_skin\": " << valid_flat << ", \"on_normal_line_flat_skin\": " << on_normal_line
       << ", \"valid_skin_cloud\": " << valid_skin << ", \"queries\": " << kQueries
       << ", \"inner_points\": " << inner->size() << ", \"repeats\": " << repeats
       << ", \"sphere_normal_error_deg\": {" << accuracy.str() << "}}";
  std::printf("%s\n", json.str().c_str());
  return 0;
}
