<?xml version="1.0"?>
<package format="3">
  <name>freehand_us_guide</name>
  <version>0.1.0</version>
  <description>
    Next-best-scan guidance for freehand 3D ultrasound: registers tracked B-mode images into a
    voxel map, finds what is unknown, blurred or hidden in acoustic shadows, and suggests linear
    and fan sweeps drawn in RViz. Ships a phantom and B-mode simulation, a simulated operator,
    a PCL scan-plane estimator and volume reconstruction for 3D Slicer.
  </description>
  <maintainer email="dev@freehand-us-guide.invalid">freehand_us_guide developers</maintainer>
  <license>BSD</license>

  <buildtool_depend>catkin</buildtool_depend>

  <build_depend>message_generation</build_depend>
  <build_export_depend>message_runtime</build_export_depend>
  <exec_depend>message_runtime</exec_depend>
  <!-- include/freehand_us_guide/scan_plane_estimator.h includes PCL and Eigen headers (export);
       PCL also for its shared libraries at run time -->
  <depend>libpcl-all-dev</depend>
  <build_depend>eigen</build_depend>
  <build_export_depend>eigen</build_export_depend>

  <depend>roscpp</depend>
  <depend>rospy</depend>
  <depend>std_msgs</depend>
  <depend>std_srvs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>tf2_ros</depend>
  <depend>tf2_eigen</depend>
  <depend>dynamic_reconfigure</depend>  <!-- calculation_node's analysis and session thresholds, live -->

  <!-- Python imports, subprocesses and launch-file nodes; test/test_package_xml.py checks them -->
  <exec_depend>tf2_py</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>interactive_markers</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>genpy</exec_depend>
  <exec_depend>rosgraph</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <build_depend>diagnostic_msgs</build_depend>  <!-- scan_plane_estimator_node publishes /diagnostics -->
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>roslaunch</exec_depend>
  <exec_depend>rosbash</exec_depend>  <!-- bench soak starts the nodes with rosrun -->
  <exec_depend>catkin</exec_depend>
  <exec_depend>rviz</exec_depend>
  <exec_depend>python3-rospkg</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-nibabel</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>rosunit</test_depend>
  <test_depend>rosnode</test_depend>
  <test_depend>gtest</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pil</test_depend>
</package>
