// scan_plane_estimator: ROS wrapper of ScanPlaneEstimator. Subscribes `inner_surface` and the
// optional `skin_surface` (sensor_msgs/PointCloud2, same frame), serves `estimate_scan_plane`,
// publishes its input counters on /diagnostics at 1 Hz. No single message can stop it: every
// cloud is checked before it is read (readCloud), a bad one is counted and the previous kept.
#include <array>
#include <cstdint>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <type_traits>

#include <diagnostic_msgs/DiagnosticArray.h>
#include <freehand_us_guide/EstimateScanPlane.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <sensor_msgs/PointField.h>
#include <tf2_eigen/tf2_eigen.h>

#include "freehand_us_guide/scan_plane_estimator.h"

namespace
{
using freehand_us_guide::CloudLayout;
using freehand_us_guide::CloudProblem;
using freehand_us_guide::CloudReading;
using freehand_us_guide::EstimateScanPlane;
using freehand_us_guide::ScanPlaneConfig;
using freehand_us_guide::ScanPlaneEstimator;
namespace reason = freehand_us_guide::reason;

static_assert(sensor_msgs::PointField::FLOAT32 == freehand_us_guide::kFloat32, "PointField FLOAT32 code");

constexpr double kWarnPeriod = 5.0;         // s, at most one warning per topic and reason
constexpr double kDiagnosticsPeriod = 1.0;  // s
constexpr std::size_t kProblems = static_cast<std::size_t>(CloudProblem::kCount);

template <typename T>
void readParam(const ros::NodeHandle& private_nh, const std::string& name, T& value)
{
  if (private_nh.hasParam(name) && !private_nh.getParam(name, value))
    throw std::invalid_argument(name + (std::is_integral_v<T> ? " must be an integer" : " must be a number"));
}

// Private parameters, named like the config fields; throws std::invalid_argument.
ScanPlaneConfig readConfig(const ros::NodeHandle& private_nh)
{
  ScanPlaneConfig config;
  readParam(private_nh, "k", config.k);
  readParam(private_nh, "min_neighbours", config.min_neighbours);
  readParam(private_nh, "search_radius", config.search_radius);
  readParam(private_nh, "skin_height", config.skin_height);
  readParam(private_nh, "flat_skin_spacing", config.flat_skin_spacing);
  readParam(private_nh, "workspace_half_size", config.workspace_half_size);
  readParam(private_nh, "workspace_centre_x", config.workspace_centre_x);
  readParam(private_nh, "workspace_centre_y", config.workspace_centre_y);
  readParam(private_nh, "image_depth", config.image_depth);
  readParam(private_nh, "max_tilt", config.max_tilt);
  readParam(private_nh, "max_queries", config.max_queries);
  readParam(private_nh, "max_cloud_points", config.max_cloud_points);
  readParam(private_nh, "cloud_queue_size", config.cloud_queue_size);
  config.validate();
  return config;
}

// The validated parameters, or nullopt after a ROS_FATAL naming the bad one.
std::optional<ScanPlaneConfig> loadConfig(const ros::NodeHandle& private_nh)
{
  try
  {
    return readConfig(private_nh);
  }
  catch (const std::invalid_argument& error)
  {
    ROS_FATAL("scan_plane_estimator: invalid parameter: %s", error.what());
    return std::nullopt;
  }
}

// The message's layout and a view of its bytes: nothing is read from data here.
CloudLayout layoutOf(const sensor_msgs::PointCloud2& message)
{
  CloudLayout layout;
  layout.height = message.height;
  layout.width = message.width;
  layout.point_step = message.point_step;
  layout.row_step = message.row_step;
  layout.is_bigendian = message.is_bigendian != 0;
  layout.fields.reserve(message.fields.size());
  for (const auto& field : message.fields)
    layout.fields.push_back({ field.name, field.offset, field.datatype, field.count });
  layout.data = message.data.data();
  layout.data_size = message.data.size();
  return layout;
}

// What one cloud topic has received.
struct TopicCounters
{
  explicit TopicCounters(std::string topic_name) : name(std::move(topic_name)) {}
  std::string name;                   // "inner_surface" or "skin_surface": the diagnostics prefix
  std::uint64_t accepted = 0;
  std::uint64_t non_finite_points = 0;  // dropped from accepted clouds
  std::size_t points = 0;               // of the surface in use
  std::array<std::uint64_t, kProblems> refused{};
};

class ScanPlaneEstimatorNode
{
public:
  ScanPlaneEstimatorNode(ros::NodeHandle& nh, const ScanPlaneConfig& config)
    : estimator_(config)
    , inner_subscriber_(nh.subscribe("inner_surface", config.cloud_queue_size, &ScanPlaneEstimatorNode::onInnerSurface,
                                     this))
    , skin_subscriber_(nh.subscribe("skin_surface", config.cloud_queue_size, &ScanPlaneEstimatorNode::onSkinSurface,
                                    this))
    , service_(nh.advertiseService("estimate_scan_plane", &ScanPlaneEstimatorNode::onEstimate, this))
    , diagnostics_publisher_(nh.advertise<diagnostic_msgs::DiagnosticArray>("/diagnostics", 1))
    , diagnostics_timer_(nh.createWallTimer(ros::WallDuration(kDiagnosticsPeriod),
                                            &ScanPlaneEstimatorNode::publishDiagnostics, this))
  {
    ROS_INFO("scan_plane_estimator: k %d, search radius %.4f m, max tilt %.4f rad, flat skin z = %.4f m until a "
             "skin cloud arrives; at most %d queries per request and %d points per cloud",
             config.k, config.search_radius, config.max_tilt, config.skin_height, config.max_queries,
             config.max_cloud_points);
  }

private:
  // Checked and read, or nullopt after counting and logging why not.
  std::optional<CloudReading> read(const sensor_msgs::PointCloud2& message, TopicCounters& counters)
  {
    CloudReading reading =
        freehand_us_guide::readCloud(layoutOf(message), static_cast<std::size_t>(estimator_.config().max_cloud_points));
    if (reading.problem != CloudProblem::kNone)
    {
      refuse(counters, reading.problem, reading.detail);
      return std::nullopt;
    }
    return reading;
  }

  void refuse(TopicCounters& counters, CloudProblem problem, const std::string& detail)
  {
    const auto count = ++counters.refused[static_cast<std::size_t>(problem)];
    ++refused_since_diagnostics_;
    warnThrottled(counters.name + "/" + freehand_us_guide::cloudProblemName(problem),
                  counters.name + " cloud refused (" + freehand_us_guide::cloudProblemName(problem) + ": " + detail +
                      "), " + std::to_string(count) + " so far; the previous surface is kept");
  }

  void accept(TopicCounters& counters, const CloudReading& reading)
  {
    ++counters.accepted;
    counters.non_finite_points += reading.non_finite;
    counters.points = reading.cloud->size();
    if (reading.non_finite > 0)
      warnThrottled(counters.name + "/non_finite_points",
                    counters.name + ": " + std::to_string(reading.non_finite) + " points with NaN or Inf dropped");
  }

  void onInnerSurface(const sensor_msgs::PointCloud2ConstPtr& message)
  {
    std::optional<CloudReading> reading = read(*message, inner_);
    if (!reading)
      return;
    try
    {
      estimator_.setInnerSurface(reading->cloud);
    }
    catch (const std::exception& error)  // e.g. bad_alloc: the node lives on
    {
      return refuse(inner_, CloudProblem::kInternalError, error.what());
    }
    inner_frame_ = message->header.frame_id;
    accept(inner_, *reading);
    ROS_DEBUG("inner surface: %zu points in %s", inner_.points, inner_frame_.c_str());
  }

  void onSkinSurface(const sensor_msgs::PointCloud2ConstPtr& message)
  {
    std::optional<CloudReading> reading = read(*message, skin_);
    if (!reading)
      return;
    if (reading->cloud->empty())
    {
      estimator_.useFlatSkin();
      accept(skin_, *reading);
      ROS_INFO("empty skin cloud: back to the flat skin z = %.4f m", estimator_.config().skin_height);
      return;
    }
    if (!inner_frame_.empty() && message->header.frame_id != inner_frame_)
      ROS_WARN_THROTTLE(10.0, "skin cloud in %s but inner surface in %s: they must share a frame",
                        message->header.frame_id.c_str(), inner_frame_.c_str());
    try
    {
      estimator_.setSkinSurface(reading->cloud);  // throws before changing anything when < 3 points
    }
    catch (const std::invalid_argument& error)
    {
      return refuse(skin_, CloudProblem::kTooFewSkinPoints, error.what());
    }
    catch (const std::exception& error)
    {
      return refuse(skin_, CloudProblem::kInternalError, error.what());
    }
    accept(skin_, *reading);
  }

  bool onEstimate(EstimateScanPlane::Request& request, EstimateScanPlane::Response& response)
  {
    // The request is already in memory (roscpp reads it whole, up to its 1 GB frame limit); the
    // limit bounds the time this single-threaded node is deaf to everything else.
    const auto limit = static_cast<std::size_t>(estimator_.config().max_queries);
    if (request.voxels.size() > limit)
    {
      ++requests_oversized_;
      ++refused_since_diagnostics_;
      warnThrottled("estimate_scan_plane/oversized", "estimate_scan_plane refused: " +
                                                         std::to_string(request.voxels.size()) + " voxels, at most " +
                                                         std::to_string(limit) + " (max_queries); " +
                                                         std::to_string(requests_oversized_) + " refused so far");
      return false;  // the client gets a ServiceException
    }
    const Eigen::Vector3d viewpoint(request.viewpoint.x, request.viewpoint.y, request.viewpoint.z);
    for (const auto& voxel : request.voxels)
    {
      const auto plane = estimator_.estimate(Eigen::Vector3d(voxel.x, voxel.y, voxel.z), viewpoint);
      if (!plane.valid)
      {
        const auto counted = voxels_refused_.find(plane.reason);
        if (counted != voxels_refused_.end())
          ++counted->second;
      }
      response.valid.push_back(plane.valid);
      response.reason.push_back(plane.reason);
      response.inner_normal.emplace_back();
      tf2::toMsg(plane.inner_normal, response.inner_normal.back());
      response.skin_point.push_back(tf2::toMsg(plane.skin_point));
      response.skin_normal.emplace_back();
      tf2::toMsg(plane.skin_normal, response.skin_normal.back());
      response.probe_pose.push_back(tf2::toMsg(plane.probe_pose));
    }
    ++requests_served_;
    voxels_answered_ += request.voxels.size();
    return true;
  }

  // One warning per key and kWarnPeriod: a flood of bad inputs cannot flood the log.
  void warnThrottled(const std::string& key, const std::string& text)
  {
    const ros::WallTime now = ros::WallTime::now();
    ros::WallTime& last = last_warning_[key];
    if (!last.isZero() && (now - last).toSec() < kWarnPeriod)
      return;
    last = now;
    ROS_WARN("%s", text.c_str());
  }

  static void add(diagnostic_msgs::DiagnosticStatus& status, const std::string& key, std::uint64_t value)
  {
    diagnostic_msgs::KeyValue pair;
    pair.key = key;
    pair.value = std::to_string(value);
    status.values.push_back(pair);
  }

  // Key of a voxel reason: "non-finite voxel" → "voxels_non_finite_voxel".
  static std::string voxelKey(std::string text)
  {
    for (char& c : text)
      if (c == ' ' || c == '-')
        c = '_';
    return "voxels_" + text;
  }

  void publishDiagnostics(const ros::WallTimerEvent&)
  {
    diagnostic_msgs::DiagnosticStatus status;
    status.name = "scan_plane_estimator";
    status.hardware_id = "scan_plane_estimator";
    status.level = refused_since_diagnostics_ > 0 ? diagnostic_msgs::DiagnosticStatus::WARN
                                                  : diagnostic_msgs::DiagnosticStatus::OK;
    status.message = std::to_string(refused_since_diagnostics_) + " inputs refused in the last period; inner surface " +
                     std::to_string(inner_.points) + " points, skin " +
                     (estimator_.hasSkinCloud() ? "cloud of " + std::to_string(skin_.points) + " points" : "flat");
    refused_since_diagnostics_ = 0;
    for (const TopicCounters* counters : { &inner_, &skin_ })
    {
      add(status, counters->name + "_accepted", counters->accepted);
      add(status, counters->name + "_points", counters->points);
      add(status, counters->name + "_non_finite_points", counters->non_finite_points);
      for (std::size_t problem = 1; problem < kProblems; ++problem)  // 0 is kNone
      {
        const char* name = freehand_us_guide::cloudProblemName(static_cast<CloudProblem>(problem));
        add(status, counters->name + "_dropped_" + name, counters->refused[problem]);
      }
    }
    add(status, "requests_served", requests_served_);
    add(status, "requests_dropped_oversized", requests_oversized_);
    add(status, "voxels_answered", voxels_answered_);
    for (const auto& [text, count] : voxels_refused_)
      add(status, voxelKey(text), count);
    add(status, "max_queries", static_cast<std::uint64_t>(estimator_.config().max_queries));
    add(status, "max_cloud_points", static_cast<std::uint64_t>(estimator_.config().max_cloud_points));
    diagnostic_msgs::DiagnosticArray array;
    array.header.stamp = ros::Time::now();
    array.status.push_back(status);
    diagnostics_publisher_.publish(array);
  }

  ScanPlaneEstimator estimator_;
  std::string inner_frame_;
  TopicCounters inner_{ "inner_surface" };
  TopicCounters skin_{ "skin_surface" };
  std::uint64_t requests_served_ = 0;
  std::uint64_t requests_oversized_ = 0;
  std::uint64_t voxels_answered_ = 0;
  // Voxels refused for their input (not for the geometry): counted by reason.
  std::map<std::string, std::uint64_t> voxels_refused_{
    { reason::kNonFiniteViewpoint, 0 }, { reason::kNonFiniteVoxel, 0 }, { reason::kVoxelOutOfRange, 0 }
  };
  std::uint64_t refused_since_diagnostics_ = 0;
  std::map<std::string, ros::WallTime> last_warning_;
  ros::Subscriber inner_subscriber_;
  ros::Subscriber skin_subscriber_;
  ros::ServiceServer service_;
  ros::Publisher diagnostics_publisher_;
  ros::WallTimer diagnostics_timer_;
};

}  // namespace

int main(int argc, char** argv)
{
  ros::init(argc, argv, "scan_plane_estimator");
  ros::NodeHandle nh;
  const std::optional<ScanPlaneConfig> config = loadConfig(ros::NodeHandle("~"));
  if (!config)
    return 1;
  ScanPlaneEstimatorNode node(nh, *config);
  ros::spin();
  return 0;
}
