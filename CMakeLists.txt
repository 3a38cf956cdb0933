cmake_minimum_required(VERSION 3.0.2)
project(freehand_us_guide)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

find_package(catkin REQUIRED COMPONENTS
  diagnostic_msgs
  dynamic_reconfigure geometry_msgs message_generation roscpp rospy sensor_msgs std_msgs std_srvs
  tf2_eigen tf2_ros visualization_msgs)
find_package(PCL 1.13 REQUIRED COMPONENTS common kdtree)  # what src/ and include/ include (test_package_xml)
find_package(Eigen3 REQUIRED)

catkin_python_setup()

add_message_files(FILES GuideStatus.msg ScanPath.msg)
add_service_files(FILES ConfirmPath.srv EstimateScanPlane.srv)
generate_messages(DEPENDENCIES geometry_msgs std_msgs)
generate_dynamic_reconfigure_options(cfg/Analysis.cfg cfg/Session.cfg)   # calculation_node's live tuning

catkin_package(
  INCLUDE_DIRS include
  LIBRARIES scan_plane_estimator
  CATKIN_DEPENDS dynamic_reconfigure geometry_msgs message_runtime roscpp rospy sensor_msgs std_msgs
                 std_srvs tf2_eigen tf2_ros visualization_msgs
  DEPENDS EIGEN3 PCL)

include_directories(include ${catkin_INCLUDE_DIRS} ${PCL_INCLUDE_DIRS} ${EIGEN3_INCLUDE_DIRS})

# --- scan_plane_estimator (C++): ROS-free core library, thin node, benchmark ---
# (section owned by the C++ scan-plane estimator work)
add_library(scan_plane_estimator src/scan_plane_estimator.cpp)
target_link_libraries(scan_plane_estimator ${PCL_LIBRARIES})
add_executable(scan_plane_estimator_node src/scan_plane_estimator_node.cpp)
add_dependencies(scan_plane_estimator_node ${${PROJECT_NAME}_EXPORTED_TARGETS} ${catkin_EXPORTED_TARGETS})
target_link_libraries(scan_plane_estimator_node scan_plane_estimator ${catkin_LIBRARIES})
add_executable(bench_scan_plane src/bench_scan_plane.cpp)
target_link_libraries(bench_scan_plane scan_plane_estimator)
install(TARGETS scan_plane_estimator
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  RUNTIME DESTINATION ${CATKIN_GLOBAL_BIN_DESTINATION})
install(TARGETS bench_scan_plane scan_plane_estimator_node RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  catkin_add_gtest(test_scan_plane_estimator test/test_scan_plane_estimator.cpp)
  target_link_libraries(test_scan_plane_estimator scan_plane_estimator)
  add_rostest(test/scan_plane_estimator.test DEPENDENCIES scan_plane_estimator_node)
  add_rostest(test/estimator_fuzz.test DEPENDENCIES scan_plane_estimator_node)
endif()
# --- end scan_plane_estimator ---

catkin_install_python(PROGRAMS
  scripts/calculation_node scripts/simulation_node scripts/operator_node scripts/probe_frames
  scripts/analyze scripts/bench scripts/confirm scripts/demo scripts/evaluate scripts/reconstruct scripts/sim2d
  scripts/replay scripts/igtl_bridge scripts/video_source scripts/tcp_stream scripts/session_recorder
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY config launch meshes rviz DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
install(DIRECTORY include/${PROJECT_NAME}/ DESTINATION ${CATKIN_PACKAGE_INCLUDE_DESTINATION})

if(CATKIN_ENABLE_TESTING)
  # Unit tests of the ROS-free core run under pytest; catkin_test_results counts its JUnit file.
  set(PYTEST_XML ${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/pytest-unit.xml)
  catkin_run_tests_target(pytest unit pytest-unit.xml
    COMMAND "/usr/bin/python3 -m pytest ${PROJECT_SOURCE_DIR}/test -q -p no:cacheprovider --ignore=${PROJECT_SOURCE_DIR}/test/integration --junitxml=${PYTEST_XML}"
    WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  # The short closed-loop evaluation: a whole simulated session through guide.launch, scored.
  set(EVALUATION_XML ${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/pytest-evaluation.xml)
  catkin_run_tests_target(pytest evaluation pytest-evaluation.xml
    COMMAND "env FREEHAND_US_GUIDE_INTEGRATION=1 /usr/bin/python3 -m pytest ${PROJECT_SOURCE_DIR}/test/integration -q -p no:cacheprovider --junitxml=${EVALUATION_XML}"
    WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_rostest(test/bad_inputs.test)
  add_rostest(test/fuzz.test)
  add_rostest(test/guide_session.test)
  add_rostest(test/guide_curved.test)
  add_rostest(test/blurred_phase.test)
  add_rostest(test/rviz_screenshot.test)
  add_rostest(test/igtl_bridge.test)
  add_rostest(test/igtl_fuzz.test)
  add_rostest(test/igtl_reference.test)
  add_rostest(test/replay_spine.test)
  add_rostest(test/replay_framegrabber.test)
  add_rostest(test/replay_bag.test)
  add_rostest(test/tcp_stream.test)
  add_rostest(test/video_source.test)
  add_rostest(test/time_offset.test)
  add_rostest(test/durability.test)
  add_rostest(test/interfaces.test)
endif()
