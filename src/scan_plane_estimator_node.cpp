// scan_plane_estimator: ROS wrapper of ScanPlaneEstimator. Subscribes `inner_surface` and the
// optional `skin_surface` (sensor_msgs/PointCloud2, same frame), serves `estimate_scan_plane`.
#include <optional>
#include <stdexcept>
#include <string>
#include <type_traits>

#include <freehand_us_guide/EstimateScanPlane.h>
#include <pcl_conversions/pcl_conversions.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <tf2_eigen/tf2_eigen.h>

#include "freehand_us_guide/scan_plane_estimator.h"

namespace
{
using freehand_us_guide::Cloud;
using freehand_us_guide::EstimateScanPlane;
using freehand_us_guide::ScanPlaneConfig;
using freehand_us_guide::ScanPlaneEstimator;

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

Cloud::Ptr toCloud(const sensor_msgs::PointCloud2& message)
{
  Cloud::Ptr cloud(new Cloud);
  pcl::fromROSMsg(message, *cloud);
  return cloud;
}

class ScanPlaneEstimatorNode
{
public:
  ScanPlaneEstimatorNode(ros::NodeHandle& nh, const ScanPlaneConfig& config)
    : estimator_(config)
    , inner_subscriber_(nh.subscribe("inner_surface", 1, &ScanPlaneEstimatorNode::onInnerSurface, this))
    , skin_subscriber_(nh.subscribe("skin_surface", 1, &ScanPlaneEstimatorNode::onSkinSurface, this))
    , service_(nh.advertiseService("estimate_scan_plane", &ScanPlaneEstimatorNode::onEstimate, this))
  {
    ROS_INFO("scan_plane_estimator: k %d, search radius %.4f m, max tilt %.4f rad, flat skin z = %.4f m until a "
             "skin cloud arrives",
             config.k, config.search_radius, config.max_tilt, config.skin_height);
  }

private:
  void onInnerSurface(const sensor_msgs::PointCloud2ConstPtr& message)
  {
    inner_frame_ = message->header.frame_id;
    estimator_.setInnerSurface(toCloud(*message));
    ROS_DEBUG("inner surface: %u points in %s", message->width * message->height, inner_frame_.c_str());
  }

  void onSkinSurface(const sensor_msgs::PointCloud2ConstPtr& message)
  {
    if (message->width * message->height == 0)
    {
      estimator_.useFlatSkin();
      ROS_INFO("empty skin cloud: back to the flat skin z = %.4f m", estimator_.config().skin_height);
      return;
    }
    if (!inner_frame_.empty() && message->header.frame_id != inner_frame_)
      ROS_WARN_THROTTLE(10.0, "skin cloud in %s but inner surface in %s: they must share a frame",
                        message->header.frame_id.c_str(), inner_frame_.c_str());
    try
    {
      estimator_.setSkinSurface(toCloud(*message));
    }
    catch (const std::invalid_argument& error)
    {
      ROS_WARN("skin cloud ignored: %s", error.what());
    }
  }

  bool onEstimate(EstimateScanPlane::Request& request, EstimateScanPlane::Response& response)
  {
    const Eigen::Vector3d viewpoint(request.viewpoint.x, request.viewpoint.y, request.viewpoint.z);
    for (const auto& voxel : request.voxels)
    {
      const auto plane = estimator_.estimate(Eigen::Vector3d(voxel.x, voxel.y, voxel.z), viewpoint);
      response.valid.push_back(plane.valid);
      response.reason.push_back(plane.reason);
      response.inner_normal.emplace_back();
      tf2::toMsg(plane.inner_normal, response.inner_normal.back());
      response.skin_point.push_back(tf2::toMsg(plane.skin_point));
      response.skin_normal.emplace_back();
      tf2::toMsg(plane.skin_normal, response.skin_normal.back());
      response.probe_pose.push_back(tf2::toMsg(plane.probe_pose));
    }
    return true;
  }

  ScanPlaneEstimator estimator_;
  std::string inner_frame_;
  ros::Subscriber inner_subscriber_;
  ros::Subscriber skin_subscriber_;
  ros::ServiceServer service_;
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
