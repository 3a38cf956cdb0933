#include "freehand_us_guide/scan_plane_estimator.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <sstream>
#include <stdexcept>
#include <unordered_set>

#include <pcl/common/point_tests.h>
#include <Eigen/Eigenvalues>

namespace freehand_us_guide
{
namespace
{
constexpr double kTolerance = 1e-9;  // m, slack of the workspace and depth bounds
constexpr double kTiltSlack = 1e-12;  // of cos(max_tilt): lets max_tilt = 0 accept the point straight above
constexpr double kCosineTie = 1e-12;  // eq. 4.9 cosines closer than this are equally good
constexpr double kCoarseFactor = 5.0;  // coarse skin sampling of eq. 4.9, in skin spacings
constexpr double kWeightWidth = 0.7;   // σ of the eq. 4.6 weights, in median neighbour distances
constexpr double kMaxTiltLimit = 1.3962634015954636;  // rad, 80°: steeper than that the face loses contact

// Closed or half-open range check that also rejects NaN.
template <typename T>
void requireRange(const char* name, T value, T low, bool low_open, T high, const char* unit)
{
  const bool above = low_open ? value > low : value >= low;
  if (above && value <= high)
    return;
  std::ostringstream message;
  message << name << " must be in " << (low_open ? "(" : "[") << low << ", " << high << "]"
          << unit << ", got " << value;
  throw std::invalid_argument(message.str());
}

pcl::PointXYZ toPoint(const Eigen::Vector3d& p)
{
  return pcl::PointXYZ(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()));
}

// Unit normal of the least-squares plane through the neighbours (eq. 4.5–4.7), sign arbitrary.
// The weights ξ_i of eq. 4.6 fall off with the distance to the query (Gaussian, σ = kWeightWidth
// × the median neighbour distance): on curved surfaces the plane of an uneven neighbourhood tilts
// towards its far side; down-weighting that side cuts the noise-free error by about 40 %
// (sphere of radius 15 mm sampled at 2 mm: largest error 2.7° unweighted, 1.6° weighted).
// ``distances_squared`` ascending, as FLANN returns them.
Eigen::Vector3d pcaNormal(const Cloud& cloud, const pcl::Indices& indices, const std::vector<float>& distances_squared)
{
  const double median_squared = distances_squared[distances_squared.size() / 2];
  const double two_sigma_squared = 2.0 * kWeightWidth * kWeightWidth * median_squared + 1e-12;
  Eigen::VectorXd weights(indices.size());
  Eigen::Matrix3Xd points(3, indices.size());
  for (std::size_t i = 0; i < indices.size(); ++i)
  {
    weights[i] = std::exp(-distances_squared[i] / two_sigma_squared);
    points.col(i) = cloud[indices[i]].getVector3fMap().cast<double>();
  }
  const Eigen::Vector3d centroid = points * weights / weights.sum();               // eq. 4.5
  const Eigen::Matrix3Xd centred = points.colwise() - centroid;
  const Eigen::Matrix3d covariance = centred * weights.asDiagonal() * centred.transpose() / weights.sum();  // eq. 4.6
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(covariance);        // eq. 4.7
  return solver.eigenvectors().col(0).normalized();  // smallest eigenvalue first
}

}  // namespace

void ScanPlaneConfig::validate() const
{
  requireRange("k", k, 3, false, 1000, "");
  requireRange("min_neighbours", min_neighbours, 3, false, k, " (at most k)");
  requireRange("search_radius", search_radius, 0.0, true, 0.1, " m");
  requireRange("skin_height", skin_height, -1.0, false, 1.0, " m");
  requireRange("flat_skin_spacing", flat_skin_spacing, 1e-4, false, 0.01, " m");
  requireRange("workspace_half_size", workspace_half_size, 0.0, true, 1.0, " m");
  requireRange("workspace_centre_x", workspace_centre_x, -1.0, false, 1.0, " m");
  requireRange("workspace_centre_y", workspace_centre_y, -1.0, false, 1.0, " m");
  requireRange("image_depth", image_depth, 0.0, true, 0.3, " m");
  requireRange("max_tilt", max_tilt, 0.0, false, kMaxTiltLimit, " rad");
  requireRange("max_queries", max_queries, 1, false, 1000000, "");
  requireRange("max_cloud_points", max_cloud_points, 1, false, 10000000, "");
  requireRange("cloud_queue_size", cloud_queue_size, 1, false, 1000, "");
}

double ScanPlaneConfig::reach() const
{
  return image_depth;
}

struct ScanPlaneEstimator::Contact
{
  const char* failure = nullptr;  // a reason:: string, or nullptr when a contact was found
  Eigen::Vector3d point = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
};

// Skin point of eq. 4.9 among the candidates offered: the one whose direction from the voxel is
// closest to n_i, among the admissible ones: in the workspace, within image_depth of the voxel and
// with P_s − P_v at most max_tilt from the skin normal (the probe aims its central beam at the
// voxel). Remembers how far the candidates got so that a failure names the first requirement
// none of them met.
class ScanPlaneEstimator::ContactSearch
{
public:
  ContactSearch(const ScanPlaneConfig& config, const Eigen::Vector3d& voxel, const Eigen::Vector3d& inner_normal)
    : config_(config)
    , voxel_(voxel)
    , inner_normal_(inner_normal)
    , reach_squared_(std::pow(config.reach() + kTolerance, 2))
    , cos_max_tilt_(std::cos(config.max_tilt))
    , sin_max_tilt_(std::sin(config.max_tilt))
  {
  }

  bool inWorkspace(const Eigen::Vector3d& p) const
  {
    return std::abs(p.x() - config_.workspace_centre_x) <= config_.workspace_half_size + kTolerance &&
           std::abs(p.y() - config_.workspace_centre_y) <= config_.workspace_half_size + kTolerance;
  }

  // Whether a probe touching skin with normal n at voxel + to_skin can tilt its axis onto to_skin.
  bool withinTilt(const Eigen::Vector3d& to_skin, const Eigen::Vector3d& n) const
  {
    return to_skin.dot(n) >= (cos_max_tilt_ - kTiltSlack) * to_skin.norm();
  }

  bool admissible(const Eigen::Vector3d& p, const Eigen::Vector3d& n) const
  {
    const Eigen::Vector3d to_skin = p - voxel_;
    const double distance_squared = to_skin.squaredNorm();
    return distance_squared <= reach_squared_ && distance_squared > kTolerance * kTolerance && inWorkspace(p) &&
           withinTilt(to_skin, n);
  }

  // The best aim from skin with normal n: n_i when it is within max_tilt of n, else the direction
  // max_tilt from n towards n_i (the closest one to n_i on the tilt cone).
  Eigen::Vector3d aim(const Eigen::Vector3d& n) const
  {
    const double along = inner_normal_.dot(n);
    if (along >= cos_max_tilt_)
      return inner_normal_;
    Eigen::Vector3d across = inner_normal_ - along * n;
    const double across_norm = across.norm();
    across = across_norm > kTolerance ? Eigen::Vector3d(across / across_norm) : n.unitOrthogonal();
    return cos_max_tilt_ * n + sin_max_tilt_ * across;
  }

  // Where the best aim from the voxel meets the plane through p with normal n (nullopt when the
  // voxel is not below that plane).
  std::optional<Eigen::Vector3d> aimedCrossing(const Eigen::Vector3d& p, const Eigen::Vector3d& n) const
  {
    const Eigen::Vector3d direction = aim(n);
    const double height = (p - voxel_).dot(n);
    if (height <= kTolerance)
      return std::nullopt;
    return Eigen::Vector3d(voxel_ + height / direction.dot(n) * direction);  // direction · n ≥ cos(80°)
  }

  bool found() const { return found_; }
  const Eigen::Vector3d& bestPoint() const { return best_.point; }

  // A skin sample p with normal n. With patch_radius > 0 the best aim's crossing of the sample's
  // tangent plane takes its place when it lies within that radius of p and is admissible: the
  // contact is then exactly on the normal line or at the tilt limit, not on the nearest sample.
  void offer(const Eigen::Vector3d& p, const Eigen::Vector3d& n, double patch_radius)
  {
    const Eigen::Vector3d to_skin = p - voxel_;
    const double distance_squared = to_skin.squaredNorm();
    if (distance_squared > reach_squared_ || distance_squared < kTolerance * kTolerance)
      return;
    any_in_reach_ = true;
    if (!inWorkspace(p))
      return;
    any_in_workspace_ = true;
    if (patch_radius > 0.0)
    {
      const std::optional<Eigen::Vector3d> crossing = aimedCrossing(p, n);
      if (crossing && (*crossing - p).squaredNorm() <= patch_radius * patch_radius && admissible(*crossing, n))
        return consider(*crossing, n, (*crossing - p).norm());
    }
    if (withinTilt(to_skin, n))
      consider(p, n, 0.0);
  }

  Contact result() const
  {
    Contact contact;
    if (!any_in_reach_)
      contact.failure = reason::kNoSkinPointWithinReach;
    else if (!any_in_workspace_)
      contact.failure = reason::kOutsideWorkspace;
    else if (!found_)
      contact.failure = reason::kTiltBeyondLimit;
    else
      contact = best_;
    return contact;
  }

private:
  // Keeps the admissible candidate closest in angle to n_i (eq. 4.9); among equally close ones
  // (crossings of several tangent planes on the normal line) the one nearest its sample.
  void consider(const Eigen::Vector3d& p, const Eigen::Vector3d& n, double offset)
  {
    const double cosine = (p - voxel_).normalized().dot(inner_normal_);  // eq. 4.9
    const bool better =
        cosine > best_cosine_ + kCosineTie || (cosine >= best_cosine_ - kCosineTie && offset < best_offset_);
    if (found_ && !better)
      return;
    found_ = true;
    best_cosine_ = cosine;
    best_offset_ = offset;
    best_.point = p;
    best_.normal = n;
  }

  const ScanPlaneConfig& config_;
  Eigen::Vector3d voxel_;
  Eigen::Vector3d inner_normal_;
  double reach_squared_;
  double cos_max_tilt_;
  double sin_max_tilt_;
  bool any_in_reach_ = false;
  bool any_in_workspace_ = false;
  bool found_ = false;
  double best_cosine_ = 0.0;
  double best_offset_ = 0.0;
  Contact best_;
};

ScanPlaneEstimator::ScanPlaneEstimator(const ScanPlaneConfig& config) : config_(config)
{
  config_.validate();
  useFlatSkin();
}

void ScanPlaneEstimator::setInnerSurface(const Cloud::ConstPtr& cloud)
{
  inner_.reset();
  if (!cloud || cloud->empty())
    return;
  inner_tree_.setInputCloud(cloud);
  inner_ = cloud;
}

void ScanPlaneEstimator::setSkinSurface(const Cloud::ConstPtr& cloud)
{
  Cloud::Ptr finite(new Cloud);
  if (cloud)
    for (const auto& point : *cloud)
      if (pcl::isFinite(point))
        finite->push_back(point);
  if (finite->size() < 3)
    throw std::invalid_argument("skin cloud needs at least 3 finite points, got " + std::to_string(finite->size()));
  skin_tree_.setInputCloud(finite);

  const int k = std::min<int>(config_.k, static_cast<int>(finite->size()));
  useFlatSkin();
  std::vector<float> nearest_distances;
  pcl::Indices indices;
  std::vector<float> distances_squared;
  for (const auto& point : *finite)
  {
    skin_tree_.nearestKSearch(point, k, indices, distances_squared);
    Eigen::Vector3d normal = pcaNormal(*finite, indices, distances_squared);
    if (normal.z() < 0.0)
      normal = -normal;  // outward is up: the probe approaches from above the body
    skin_points_.push_back(point.getVector3fMap().cast<double>());
    skin_normals_.push_back(normal);
    skin_patch_radii_.push_back(std::sqrt(static_cast<double>(distances_squared.back())));
    nearest_distances.push_back(std::sqrt(distances_squared[1]));
  }

  // One skin point per cube of kCoarseFactor typical spacings: the first pass of the search.
  const auto median = nearest_distances.begin() + nearest_distances.size() / 2;
  std::nth_element(nearest_distances.begin(), median, nearest_distances.end());
  coarse_spacing_ = std::max(kCoarseFactor * static_cast<double>(*median), 1e-4);
  std::unordered_set<std::int64_t> occupied;
  Cloud::Ptr coarse(new Cloud);
  for (std::size_t i = 0; i < skin_points_.size(); ++i)
  {
    const Eigen::Vector3d cell = (skin_points_[i] / coarse_spacing_).array().floor();
    const auto key = (static_cast<std::int64_t>(cell.x()) * 1000003 + static_cast<std::int64_t>(cell.y())) * 1000003 +
                     static_cast<std::int64_t>(cell.z());
    if (occupied.insert(key).second)
    {
      coarse->push_back((*finite)[i]);
      coarse_to_skin_.push_back(static_cast<int>(i));
    }
  }
  coarse_tree_.setInputCloud(coarse);
}

void ScanPlaneEstimator::useFlatSkin()
{
  skin_points_.clear();
  skin_normals_.clear();
  skin_patch_radii_.clear();
  coarse_to_skin_.clear();
  coarse_spacing_ = kCoarseFactor * config_.flat_skin_spacing;
}

std::optional<Eigen::Vector3d> ScanPlaneEstimator::innerNormal(const Eigen::Vector3d& voxel,
                                                               const Eigen::Vector3d& viewpoint) const
{
  if (!inner_ || static_cast<int>(inner_->size()) < config_.min_neighbours)
    return std::nullopt;
  pcl::Indices indices;
  std::vector<float> distances_squared;
  inner_tree_.nearestKSearch(toPoint(voxel), config_.k, indices, distances_squared);
  const float radius_squared = static_cast<float>(config_.search_radius * config_.search_radius);
  std::size_t within = 0;
  while (within < indices.size() && distances_squared[within] <= radius_squared)
    ++within;  // FLANN returns neighbours nearest first
  if (static_cast<int>(within) < config_.min_neighbours)
    return std::nullopt;
  indices.resize(within);
  distances_squared.resize(within);
  Eigen::Vector3d normal = pcaNormal(*inner_, indices, distances_squared);
  if (normal.dot(viewpoint - voxel) < 0.0)
    normal = -normal;  // eq. 4.8
  return normal;
}

void ScanPlaneEstimator::offerFlatSkin(const Eigen::Vector2d& centre, double radius, double spacing,
                                       ContactSearch& search) const
{
  // Grid anchored at the workspace centre, so that the coarse samples are also fine samples.
  const Eigen::Vector2d anchor(config_.workspace_centre_x, config_.workspace_centre_y);
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  const long row_first = std::lround(std::ceil((centre.y() - radius - anchor.y()) / spacing));
  const long row_last = std::lround(std::floor((centre.y() + radius - anchor.y()) / spacing));
  for (long row = row_first; row <= row_last; ++row)
  {
    const double y = anchor.y() + row * spacing;
    const double half_chord = std::sqrt(std::max(0.0, radius * radius - std::pow(y - centre.y(), 2)));
    const long column_first = std::lround(std::ceil((centre.x() - half_chord - anchor.x()) / spacing));
    const long column_last = std::lround(std::floor((centre.x() + half_chord - anchor.x()) / spacing));
    for (long column = column_first; column <= column_last; ++column)
      search.offer(Eigen::Vector3d(anchor.x() + column * spacing, y, config_.skin_height), up,
                   0.0);  // the flat skin's best aim is tried first, in findContact
  }
}

void ScanPlaneEstimator::offerSkinCloud(const Eigen::Vector3d& centre, double radius, bool coarse,
                                        ContactSearch& search) const
{
  pcl::Indices indices;
  std::vector<float> distances_squared;
  (coarse ? coarse_tree_ : skin_tree_).radiusSearch(toPoint(centre), radius, indices, distances_squared, 0);
  for (auto index : indices)
  {
    if (coarse)
      index = coarse_to_skin_[index];
    search.offer(skin_points_[index], skin_normals_[index], skin_patch_radii_[index]);
  }
}

void ScanPlaneEstimator::offerWithinReach(const Eigen::Vector3d& voxel, bool coarse, ContactSearch& search) const
{
  if (hasSkinCloud())
    return offerSkinCloud(voxel, config_.reach(), coarse, search);
  const double rise = config_.skin_height - voxel.z();
  const double disc_squared = std::pow(config_.reach(), 2) - rise * rise;
  if (disc_squared >= 0.0)
    offerFlatSkin(voxel.head<2>(), std::sqrt(disc_squared), coarse ? coarse_spacing_ : config_.flat_skin_spacing,
                  search);
}

ScanPlaneEstimator::Contact ScanPlaneEstimator::findContact(const Eigen::Vector3d& voxel,
                                                            const Eigen::Vector3d& inner_normal) const
{
  if (!hasSkinCloud())
  {
    // Flat skin: where the best aim from the voxel meets z = skin_height, if admissible there.
    const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
    const ContactSearch search(config_, voxel, inner_normal);
    const std::optional<Eigen::Vector3d> crossing =
        search.aimedCrossing(Eigen::Vector3d(voxel.x(), voxel.y(), config_.skin_height), up);
    if (crossing && search.admissible(*crossing, up))
      return Contact{ nullptr, *crossing, up };
  }
  // Eq. 4.9 in two passes: coarse samples within reach, then every sample around the best one.
  ContactSearch coarse(config_, voxel, inner_normal);
  offerWithinReach(voxel, true, coarse);
  if (!coarse.found())
  {
    ContactSearch full(config_, voxel, inner_normal);  // exact reason, or a contact the coarse pass missed
    offerWithinReach(voxel, false, full);
    return full.result();
  }
  ContactSearch fine(config_, voxel, inner_normal);
  if (hasSkinCloud())
    offerSkinCloud(coarse.bestPoint(), 2.0 * coarse_spacing_, false, fine);
  else
    offerFlatSkin(coarse.bestPoint().head<2>(), 1.5 * coarse_spacing_, config_.flat_skin_spacing, fine);
  return fine.result();
}

ScanPlane ScanPlaneEstimator::estimate(const Eigen::Vector3d& voxel, const Eigen::Vector3d& viewpoint) const
{
  ScanPlane plane;
  // Checked first: NaN would pass every comparison below unnoticed, and a far voxel's float
  // conversion for the k-d tree overflows.
  if (!viewpoint.allFinite())
  {
    plane.reason = reason::kNonFiniteViewpoint;
    return plane;
  }
  if (!voxel.allFinite())
  {
    plane.reason = reason::kNonFiniteVoxel;
    return plane;
  }
  if (voxel.cwiseAbs().maxCoeff() > kMaxCoordinate)
  {
    plane.reason = reason::kVoxelOutOfRange;
    return plane;
  }
  const std::optional<Eigen::Vector3d> normal = innerNormal(voxel, viewpoint);
  if (!normal)
  {
    plane.reason = reason::kTooFewNeighbours;
    return plane;
  }
  plane.inner_normal = *normal;
  const Contact contact = findContact(voxel, *normal);
  if (contact.failure)
  {
    plane.reason = contact.failure;
    return plane;
  }
  plane.valid = true;
  plane.skin_point = contact.point;
  plane.skin_normal = contact.normal;
  plane.probe_pose = probePose(contact.point, contact.normal, voxel, *normal);
  return plane;
}

std::vector<ScanPlane> ScanPlaneEstimator::estimate(const std::vector<Eigen::Vector3d>& voxels,
                                                    const Eigen::Vector3d& viewpoint) const
{
  std::vector<ScanPlane> planes;
  planes.reserve(voxels.size());
  for (const auto& voxel : voxels)
    planes.push_back(estimate(voxel, viewpoint));
  return planes;
}

Eigen::Isometry3d probePose(const Eigen::Vector3d& skin_point, const Eigen::Vector3d& skin_normal,
                            const Eigen::Vector3d& voxel, const Eigen::Vector3d& inner_normal)
{
  const Eigen::Vector3d z = (skin_point - voxel).normalized();  // the central beam (−z) hits the voxel
  Eigen::Vector3d x = skin_normal.cross(z);  // contact line: in the skin's tangent plane
  Eigen::Vector3d y;
  if (x.norm() > 1e-6 * skin_normal.norm())
  {
    x.normalize();
    y = z.cross(x);
  }
  else
  {
    y = z.cross(inner_normal);  // upright: the image plane holds n_i
    y = y.norm() > 1e-6 ? Eigen::Vector3d(y.normalized()) : z.unitOrthogonal();  // n_i along z: any plane
    x = y.cross(z);
  }
  Eigen::Matrix3d rotation;
  rotation.col(0) = x;
  rotation.col(1) = y;
  rotation.col(2) = z;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.linear() = rotation;
  pose.translation() = skin_point;
  return pose;
}

const char* cloudProblemName(CloudProblem problem)
{
  switch (problem)
  {
    case CloudProblem::kNone:
      return "none";
    case CloudProblem::kTooLarge:
      return "too_large";
    case CloudProblem::kBadRowStep:
      return "bad_row_step";
    case CloudProblem::kBadDataSize:
      return "bad_data_size";
    case CloudProblem::kBadEndianness:
      return "bad_endianness";
    case CloudProblem::kMissingField:
      return "missing_field";
    case CloudProblem::kDuplicateField:
      return "duplicate_field";
    case CloudProblem::kBadFieldType:
      return "bad_field_type";
    case CloudProblem::kBadFieldOffset:
      return "bad_field_offset";
    case CloudProblem::kOutOfRange:
      return "out_of_range";
    case CloudProblem::kNoFinitePoints:
      return "no_finite_points";
    case CloudProblem::kTooFewSkinPoints:
      return "too_few_skin_points";
    case CloudProblem::kInternalError:
      return "internal_error";
    case CloudProblem::kCount:
      break;
  }
  return "unknown";
}

namespace
{
bool hostIsBigEndian()
{
  const std::uint16_t one = 1;
  unsigned char first = 0;
  std::memcpy(&first, &one, 1);
  return first == 0;
}

CloudReading refused(CloudProblem problem, const std::string& detail)
{
  CloudReading reading;
  reading.problem = problem;
  reading.detail = detail;
  return reading;
}
}  // namespace

CloudReading readCloud(const CloudLayout& layout, std::size_t max_points)
{
  const std::uint64_t points = std::uint64_t{ layout.width } * layout.height;  // < 2^64: no overflow
  if (points > max_points)
    return refused(CloudProblem::kTooLarge, std::to_string(layout.width) + " x " + std::to_string(layout.height) +
                                                " points, at most " + std::to_string(max_points));
  const std::uint64_t row_bytes = std::uint64_t{ layout.width } * layout.point_step;
  if (layout.row_step < row_bytes)
    return refused(CloudProblem::kBadRowStep, "row_step " + std::to_string(layout.row_step) + " < width " +
                                                  std::to_string(layout.width) + " x point_step " +
                                                  std::to_string(layout.point_step));
  const std::uint64_t expected = std::uint64_t{ layout.height } * layout.row_step;
  if (layout.data_size != expected || (layout.data_size > 0 && !layout.data))
    return refused(CloudProblem::kBadDataSize, std::to_string(layout.data_size) + " data bytes, height " +
                                                   std::to_string(layout.height) + " x row_step " +
                                                   std::to_string(layout.row_step) + " = " + std::to_string(expected));
  CloudReading reading;
  reading.cloud.reset(new Cloud);
  if (points == 0)
    return reading;  // nothing to read: an empty surface
  if (layout.is_bigendian != hostIsBigEndian())
    return refused(CloudProblem::kBadEndianness,
                   std::string("is_bigendian ") + (layout.is_bigendian ? "true" : "false") + " on a " +
                       (hostIsBigEndian() ? "big" : "little") + "-endian host");

  std::uint32_t offsets[3] = { 0, 0, 0 };
  const char* const names[3] = { "x", "y", "z" };
  for (int axis = 0; axis < 3; ++axis)
  {
    const CloudField* found = nullptr;
    for (const CloudField& field : layout.fields)
    {
      if (field.name != names[axis])
        continue;
      if (found)
        return refused(CloudProblem::kDuplicateField, std::string("two '") + names[axis] + "' fields");
      found = &field;
    }
    if (!found)
      return refused(CloudProblem::kMissingField, std::string("no '") + names[axis] + "' field");
    if (found->datatype != kFloat32 || found->count != 1)
      return refused(CloudProblem::kBadFieldType, std::string("'") + names[axis] + "' has datatype " +
                                                      std::to_string(found->datatype) + " and count " +
                                                      std::to_string(found->count) + ", not FLOAT32 (7) x 1");
    if (std::uint64_t{ found->offset } + sizeof(float) > layout.point_step)
      return refused(CloudProblem::kBadFieldOffset, std::string("'") + names[axis] + "' at offset " +
                                                        std::to_string(found->offset) + " + 4 > point_step " +
                                                        std::to_string(layout.point_step));
    offsets[axis] = found->offset;
  }

  // Every byte read below is inside data: offset + 4 ≤ point_step, width·point_step ≤ row_step,
  // height·row_step = data size.
  reading.cloud->reserve(points);
  for (std::uint64_t row = 0; row < layout.height; ++row)
  {
    const std::uint8_t* row_start = layout.data + row * layout.row_step;
    for (std::uint64_t column = 0; column < layout.width; ++column)
    {
      const std::uint8_t* point = row_start + column * layout.point_step;
      float xyz[3];
      for (int axis = 0; axis < 3; ++axis)
        std::memcpy(&xyz[axis], point + offsets[axis], sizeof(float));  // unaligned-safe
      if (!std::isfinite(xyz[0]) || !std::isfinite(xyz[1]) || !std::isfinite(xyz[2]))
      {
        ++reading.non_finite;
        continue;
      }
      for (int axis = 0; axis < 3; ++axis)
        if (std::abs(xyz[axis]) > kMaxCoordinate)
          return refused(CloudProblem::kOutOfRange,
                         "point " + std::to_string(row * layout.width + column) + " has " + names[axis] + " = " +
                             std::to_string(xyz[axis]) + " m, beyond +-" +
                             std::to_string(static_cast<int>(kMaxCoordinate)) + " m");
      reading.cloud->push_back(pcl::PointXYZ(xyz[0], xyz[1], xyz[2]));
    }
  }
  if (reading.cloud->empty())
    return refused(CloudProblem::kNoFinitePoints, "all " + std::to_string(points) + " points have a NaN or Inf");
  return reading;
}

}  // namespace freehand_us_guide
