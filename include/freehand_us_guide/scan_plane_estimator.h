// Scan-plane estimator for blurred voxels (thesis §4.4): the probe pose whose central beam runs
// through a voxel as close to the inner-surface normal there as the probe's tilt allows, so that
// the (linear, parallel) beams meet the surface head-on.
// ROS-free: Eigen and PCL only. Every length is in metres, every position in the frame of
// the inner-surface cloud (map, z up).
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

namespace freehand_us_guide
{
using Cloud = pcl::PointCloud<pcl::PointXYZ>;

// Why a voxel got no scan plane; the strings are part of the service interface.
namespace reason
{
inline constexpr const char* kTooFewNeighbours = "too few neighbours";
inline constexpr const char* kNoSkinPointWithinReach = "no skin point within reach";
inline constexpr const char* kOutsideWorkspace = "outside workspace";
inline constexpr const char* kTiltBeyondLimit = "probe would tilt beyond max_tilt";
inline constexpr const char* kNonFiniteViewpoint = "non-finite viewpoint";
inline constexpr const char* kNonFiniteVoxel = "non-finite voxel";
inline constexpr const char* kVoxelOutOfRange = "voxel out of range";
}  // namespace reason

// Largest |x|, |y| or |z| of a cloud point or a voxel, m. A scan lies within metres of the
// tracker's origin; beyond this the data is corrupt, and squared distances overflow float.
inline constexpr double kMaxCoordinate = 1000.0;

// Field names are the node's private parameter names.
struct ScanPlaneConfig
{
  int k = 20;                          // nearest neighbours of the PCA normal (eq. 4.5–4.7)
  int min_neighbours = 6;              // fewer of them within search_radius: no normal
  double search_radius = 0.01;         // m, neighbours farther from the voxel are ignored
  double skin_height = -0.10;          // m, flat skin z = skin_height when no skin cloud is set
  double flat_skin_spacing = 0.001;    // m, sampling of the flat skin for the eq. 4.9 search
  double workspace_half_size = 0.05;   // m, probe contact points stay in this square
  double workspace_centre_x = 0.0;     // m
  double workspace_centre_y = 0.0;     // m
  double image_depth = 0.0687;         // m, deepest imaged point below the transducer face
  double max_tilt = 1.0471975511965976;  // rad, largest angle between the probe axis and n_s (60°)
  // Input limits of the node: a service request with more voxels is refused (the calculation
  // node sends at most node/blurred_queries, 5000); a cloud with more points is refused.
  int max_queries = 10000;
  int max_cloud_points = 1000000;
  int cloud_queue_size = 10;  // clouds waiting per topic; more are dropped uncounted by roscpp

  // Throws std::invalid_argument naming the parameter and its allowed range.
  void validate() const;
  // Farthest a skin point can be from a voxel that its central beam still shows: image_depth.
  double reach() const;
};

struct ScanPlane
{
  bool valid = false;
  std::string reason;                  // empty when valid
  Eigen::Vector3d inner_normal = Eigen::Vector3d::Zero();  // n_i, towards the viewpoint
  Eigen::Vector3d skin_point = Eigen::Vector3d::Zero();    // P_s, probe contact point
  Eigen::Vector3d skin_normal = Eigen::Vector3d::Zero();   // n_s, outward
  // Probe frame in map: origin P_s, z = normalize(P_s − P_v) (up the handle; the central beam
  // travels along −z through the voxel), x ⟂ n_s along the contact line, image plane = x–z.
  Eigen::Isometry3d probe_pose = Eigen::Isometry3d::Identity();
};

class ScanPlaneEstimator
{
public:
  // Starts with an empty inner surface and the flat skin; throws like ScanPlaneConfig::validate.
  explicit ScanPlaneEstimator(const ScanPlaneConfig& config);

  const ScanPlaneConfig& config() const { return config_; }

  // Boundary points of the inclusions; builds the k-d tree once per cloud.
  void setInnerSurface(const Cloud::ConstPtr& cloud);
  // Skin points from the initial scan; their outward (upward) normals are estimated here.
  // Throws std::invalid_argument when the cloud has fewer than 3 finite points.
  void setSkinSurface(const Cloud::ConstPtr& cloud);
  // Back to the flat skin z = skin_height.
  void useFlatSkin();
  bool hasSkinCloud() const { return !skin_points_.empty(); }

  // Unit PCA normal of the inner surface at the voxel, flipped towards the viewpoint
  // (eq. 4.5–4.8); nullopt when fewer than min_neighbours points lie within search_radius.
  std::optional<Eigen::Vector3d> innerNormal(const Eigen::Vector3d& voxel,
                                             const Eigen::Vector3d& viewpoint) const;

  // A non-finite viewpoint or voxel, or a voxel beyond kMaxCoordinate, gets no plane (its reason).
  ScanPlane estimate(const Eigen::Vector3d& voxel, const Eigen::Vector3d& viewpoint) const;
  std::vector<ScanPlane> estimate(const std::vector<Eigen::Vector3d>& voxels,
                                  const Eigen::Vector3d& viewpoint) const;

private:
  struct Contact;
  class ContactSearch;

  // P_s and n_s for the voxel and its normal, or the reason there are none.
  Contact findContact(const Eigen::Vector3d& voxel, const Eigen::Vector3d& inner_normal) const;
  // Offer the search skin samples: the flat skin's grid points in a horizontal disc, or the
  // (coarse) skin cloud points in a ball, or those within reach of the voxel. Skin cloud points
  // also offer the best aim on their tangent plane (ContactSearch::offer).
  void offerFlatSkin(const Eigen::Vector2d& centre, double radius, double spacing, ContactSearch& search) const;
  void offerSkinCloud(const Eigen::Vector3d& centre, double radius, bool coarse, ContactSearch& search) const;
  void offerWithinReach(const Eigen::Vector3d& voxel, bool coarse, ContactSearch& search) const;

  ScanPlaneConfig config_;
  Cloud::ConstPtr inner_;
  pcl::KdTreeFLANN<pcl::PointXYZ> inner_tree_;
  pcl::KdTreeFLANN<pcl::PointXYZ> skin_tree_;
  std::vector<Eigen::Vector3d> skin_points_;
  std::vector<Eigen::Vector3d> skin_normals_;
  std::vector<double> skin_patch_radii_;  // extent of each skin normal's neighbourhood
  pcl::KdTreeFLANN<pcl::PointXYZ> coarse_tree_;  // subsample of the skin cloud
  std::vector<int> coarse_to_skin_;
  double coarse_spacing_ = 0.0;  // m, of the coarse pass (skin cloud or flat grid)
};

// Probe frame at the contact point aimed at the voxel: z = normalize(skin_point − voxel), tilted
// about the contact line x = normalize(skin_normal × z), y = z × x. When the voxel lies straight
// below along skin_normal, the image plane holds inner_normal (any plane if that is along z too).
Eigen::Isometry3d probePose(const Eigen::Vector3d& skin_point, const Eigen::Vector3d& skin_normal,
                            const Eigen::Vector3d& voxel, const Eigen::Vector3d& inner_normal);

// --- Incoming point clouds: a sensor_msgs/PointCloud2 checked and read without ROS ---------

// Datatype code of a 32-bit float field, the same in sensor_msgs/PointField and pcl::PCLPointField.
inline constexpr std::uint8_t kFloat32 = 7;

struct CloudField
{
  std::string name;
  std::uint32_t offset = 0;  // bytes from the start of a point
  std::uint8_t datatype = 0;
  std::uint32_t count = 0;
};

// A PointCloud2's layout as received and a view of its data (not owned).
struct CloudLayout
{
  std::uint32_t height = 0;
  std::uint32_t width = 0;
  std::uint32_t point_step = 0;  // bytes
  std::uint32_t row_step = 0;    // bytes
  bool is_bigendian = false;
  std::vector<CloudField> fields;
  const std::uint8_t* data = nullptr;
  std::size_t data_size = 0;
};

// Why a cloud is refused; readCloud checks in this order and names the first failure. The last
// three are the node's (a skin cloud too small for normals, an exception while indexing).
enum class CloudProblem
{
  kNone,
  kTooLarge,          // width·height > max_points
  kBadRowStep,        // row_step < width·point_step
  kBadDataSize,       // data size ≠ height·row_step
  kBadEndianness,     // is_bigendian differs from the host's
  kMissingField,      // no x, y or z field
  kDuplicateField,    // x, y or z twice
  kBadFieldType,      // x, y or z not FLOAT32 with count 1
  kBadFieldOffset,    // x, y or z offset + 4 > point_step
  kOutOfRange,        // a finite coordinate beyond kMaxCoordinate
  kNoFinitePoints,    // points, but none with three finite coordinates
  kTooFewSkinPoints,  // a skin cloud with 1 or 2 finite points
  kInternalError,     // an exception while building the surface
  kCount
};

// snake_case name of a problem ("bad_row_step"): the log's word and the /diagnostics key.
const char* cloudProblemName(CloudProblem problem);

struct CloudReading
{
  CloudProblem problem = CloudProblem::kNone;
  std::string detail;          // the numbers that show the problem, for the log
  Cloud::Ptr cloud;            // the finite points, when problem == kNone
  std::size_t non_finite = 0;  // points dropped: a coordinate NaN or ±Inf (PCL's is_dense = false)
};

// Checks the layout against the data (64-bit arithmetic: no overflow) and reads x, y, z of every
// point, row by row with row_step. Non-finite points are dropped, not refused: organised clouds
// mark missing points so. A cloud without points needs no fields; its sizes must still agree.
CloudReading readCloud(const CloudLayout& layout, std::size_t max_points);

}  // namespace freehand_us_guide
