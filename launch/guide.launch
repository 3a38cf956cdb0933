<launch>
  <!-- Guided freehand 3D ultrasound. sim:=true (default) simulates the phantom, the B-mode
       images and the operator; sim:=false expects a real tracker on tf (map → camera_link)
       and a real image stream on image_topic. -->
  <arg name="sim" default="true" doc="simulate phantom, images and operator"/>
  <arg name="rviz" default="true" doc="show the operator display"/>
  <arg name="voxel_size" default="0.002" doc="voxel edge length of the guidance map, m"/>
  <arg name="record" default="false" doc="record /us/image, tf and /guide/* to a rosbag"/>
  <arg name="bag_prefix" default="$(env HOME)/.ros/freehand_us_guide" doc="rosbag file prefix when record:=true"/>
  <arg name="results_dir" default="" doc="write summary.json and coverage.png here when the session is done"/>
  <arg name="image_topic" default="/us/image" doc="B-mode image stream (sensor_msgs/Image, mono8)"/>
  <arg name="phantom" default="$(find freehand_us_guide)/config/phantom_thesis.yaml" doc="phantom YAML (sim:=true)"/>
  <arg name="seed" default="0" doc="operator noise seed (sim:=true)"/>
  <arg name="simulation_config" default="$(find freehand_us_guide)/config/simulation.yaml"
       doc="renderer and operator parameters (sim:=true)"/>
  <arg name="guide_config" default="$(find freehand_us_guide)/config/guide.yaml" doc="calculation_node parameters"/>
  <arg name="strategy" default="guided"
       doc="guided, or a baseline for evaluation: single_resolution, raster, random, initial_only"/>
  <arg name="estimator" default="true" doc="start the PCL scan-plane estimator for the blurred phase"/>

  <rosparam file="$(find freehand_us_guide)/config/probe.yaml" command="load" ns="probe"/>
  <node pkg="freehand_us_guide" type="probe_frames" name="probe_frames"/>

  <node pkg="freehand_us_guide" type="calculation_node" name="calculation_node" output="screen">
    <rosparam file="$(arg guide_config)" command="load"/>
    <param name="roi/voxel_size" value="$(arg voxel_size)"/>
    <param name="node/results_dir" value="$(arg results_dir)"/>
    <param name="session/strategy" value="$(arg strategy)"/>
    <param name="session/seed" value="$(arg seed)"/>
    <remap from="us/image" to="$(arg image_topic)"/>
  </node>

  <node if="$(arg estimator)" pkg="freehand_us_guide" type="scan_plane_estimator_node" name="scan_plane_estimator"
        output="screen">
    <rosparam file="$(find freehand_us_guide)/config/scan_plane_estimator.yaml" command="load"/>
    <remap from="inner_surface" to="/guide/inner_surface"/>
    <remap from="skin_surface" to="/guide/skin_surface"/>
    <remap from="estimate_scan_plane" to="/guide/estimate_scan_plane"/>
  </node>

  <group if="$(arg sim)">
    <node pkg="freehand_us_guide" type="simulation_node" name="simulation_node" output="screen">
      <rosparam file="$(arg simulation_config)" command="load"/>
      <param name="phantom" value="$(arg phantom)"/>
      <remap from="us/image" to="$(arg image_topic)"/>
    </node>
    <node pkg="freehand_us_guide" type="operator_node" name="operator_node" output="screen">
      <rosparam file="$(arg simulation_config)" command="load"/>
      <param name="seed" value="$(arg seed)"/>
    </node>
  </group>

  <node if="$(arg record)" pkg="rosbag" type="record" name="record"
        args="-o $(arg bag_prefix) /us/image /tf /tf_static /guide/status /guide/scan_path /guide/markers /guide/inner_surface"/>
  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find freehand_us_guide)/rviz/guide.rviz"/>
</launch>
