<launch>
  <!-- Guided freehand 3D ultrasound. source:=sim (default) simulates the phantom, the B-mode
       images and the operator; the other sources bring real images and poses in
       (docs/hardware.md): igtl (OpenIGTLink: PlusServer, 3D Slicer), replay (a PLUS sequence or
       a rosbag), video (a frame grabber or a video file), tcp (the thesis's Verasonics stream).
       sim:=false with the default source expects your own tracker on tf (map → camera_link)
       and your own image stream on image_topic. -->
  <arg name="source" default="sim" doc="sim | igtl | replay | video | tcp"/>
  <arg name="sim" default="$(eval source == 'sim')" doc="simulate phantom, images and operator"/>
  <arg name="roi" default="config" doc="config: the region of interest of guide_config; auto: the box around the first frames' sweep"/>
  <arg name="time_offset" default="0.0" doc="s, the pose is looked up at image stamp + time_offset"/>
  <arg name="igtl_host" default="127.0.0.1" doc="OpenIGTLink server (source:=igtl)"/>
  <arg name="igtl_port" default="18944" doc="OpenIGTLink port (source:=igtl; PlusServer's default)"/>
  <arg name="igtl_config" default="$(find freehand_us_guide)/config/igtl_bridge.yaml" doc="igtl_bridge parameters"/>
  <arg name="replay_file" default="" doc="PLUS sequence (.igs.mha) or rosbag to play (source:=replay)"/>
  <arg name="plus_config" default="" doc="PLUS device-set XML with the ImageToProbe calibration (replay, igtl)"/>
  <arg name="replay_rate" default="1.0" doc="replay speed factor"/>
  <arg name="replay_loop" default="false" doc="replay again from the start when it ends"/>
  <arg name="video_device" default="0" doc="V4L2 device number or path, or a video file (source:=video)"/>
  <arg name="video_config" default="$(find freehand_us_guide)/config/video_source.yaml" doc="video_source parameters (crop, pixel size)"/>
  <arg name="tcp_port" default="18950" doc="port tcp_stream listens on (source:=tcp)"/>
  <arg name="tcp_host" default="127.0.0.1" doc="address tcp_stream listens on (source:=tcp; 0.0.0.0 for a scanner on the network)"/>
  <arg name="rviz" default="true" doc="show the operator display"/>
  <arg name="voxel_size" default="0.002" doc="voxel edge length of the guidance map, m"/>
  <arg name="record" default="true"
       doc="record image_topic, tf and /guide/* into the session folder (a restarted node registers what it missed)"/>
  <arg name="sessions" default="$(env HOME)/.ros/freehand_us_guide/sessions" doc="where a new session's folder is made"/>
  <arg name="resume" default="false" doc="a session folder of an earlier run to continue; false: a new session"/>
  <arg name="session_dir" default="$(eval arg('resume') if str(arg('resume')).lower() != 'false' else arg('sessions') + '/' + anon('session'))"
       doc="this session's state and recording; a respawned calculation_node continues from it"/>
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
  <!-- A replay runs on the recording's clock (/clock from the replay node). -->
  <param if="$(eval source == 'replay')" name="/use_sim_time" value="true"/>
  <node pkg="freehand_us_guide" type="probe_frames" name="probe_frames"/>

  <!-- It respawns: on start it continues from the latest state saved in session_dir and
       registers the images it missed from the recording (docs/durability.md). -->
  <node pkg="freehand_us_guide" type="calculation_node" name="calculation_node" output="screen"
        respawn="true" respawn_delay="1">
    <rosparam file="$(arg guide_config)" command="load"/>
    <param name="node/session_dir" type="str" value="$(arg session_dir)"/>
    <param name="roi/voxel_size" value="$(arg voxel_size)"/>
    <param name="node/results_dir" type="str" value="$(arg results_dir)"/>
    <param name="session/strategy" type="str" value="$(arg strategy)"/>
    <param name="session/seed" value="$(arg seed)"/>
    <param name="node/roi_auto" value="$(eval roi == 'auto')"/>
    <param name="node/time_offset" value="$(arg time_offset)"/>
    <remap from="us/image" to="$(arg image_topic)"/>
  </node>

  <node if="$(eval source == 'replay')" pkg="freehand_us_guide" type="replay" name="replay" output="screen"
        required="false">
    <param name="file" value="$(arg replay_file)"/>
    <param name="plus_config" value="$(arg plus_config)"/>
    <param name="rate" value="$(arg replay_rate)"/>
    <param name="loop" value="$(arg replay_loop)"/>
    <remap from="us/image" to="$(arg image_topic)"/>
  </node>
  <node if="$(eval source == 'igtl')" pkg="freehand_us_guide" type="igtl_bridge" name="igtl_bridge" output="screen">
    <rosparam file="$(arg igtl_config)" command="load"/>
    <param name="host" value="$(arg igtl_host)"/>
    <param name="port" value="$(arg igtl_port)"/>
    <param name="plus_config" value="$(arg plus_config)"/>
    <remap from="us/image" to="$(arg image_topic)"/>
  </node>
  <node if="$(eval source == 'video')" pkg="freehand_us_guide" type="video_source" name="video_source" output="screen">
    <rosparam file="$(arg video_config)" command="load"/>
    <param name="device" value="$(arg video_device)"/>
    <remap from="us/image" to="$(arg image_topic)"/>
  </node>
  <node if="$(eval source == 'tcp')" pkg="freehand_us_guide" type="tcp_stream" name="tcp_stream" output="screen">
    <param name="host" value="$(arg tcp_host)"/>
    <param name="port" value="$(arg tcp_port)"/>
    <remap from="us/image" to="$(arg image_topic)"/>
  </node>

  <node if="$(arg estimator)" pkg="freehand_us_guide" type="scan_plane_estimator_node" name="scan_plane_estimator"
        output="screen">
    <rosparam file="$(find freehand_us_guide)/config/scan_plane_estimator.yaml" command="load"/>
    <remap from="inner_surface" to="/guide/inner_surface"/>
    <!-- the skin calculation_node fuses from contact points (and a depth camera's /guide/skin_surface) -->
    <remap from="skin_surface" to="/guide/skin_estimate"/>
    <remap from="estimate_scan_plane" to="/guide/estimate_scan_plane"/>
  </node>

  <group if="$(arg sim)">
    <node pkg="freehand_us_guide" type="simulation_node" name="simulation_node" output="screen">
      <rosparam file="$(arg simulation_config)" command="load"/>
      <param name="phantom" type="str" value="$(arg phantom)"/>
      <remap from="us/image" to="$(arg image_topic)"/>
    </node>
    <node pkg="freehand_us_guide" type="operator_node" name="operator_node" output="screen">
      <rosparam file="$(arg simulation_config)" command="load"/>
      <param name="phantom" type="str" value="$(arg phantom)"/>
      <param name="seed" value="$(arg seed)"/>
    </node>
  </group>

  <node if="$(arg record)" pkg="freehand_us_guide" type="session_recorder" name="session_recorder" output="screen"
        respawn="true" respawn_delay="1">
    <param name="session_dir" type="str" value="$(arg session_dir)"/>
    <rosparam param="topics" subst_value="true">[$(arg image_topic), /tf, /tf_static, /guide/status, /guide/scan_path, /guide/markers, /guide/inner_surface, /guide/skin_estimate]</rosparam>
  </node>
  <!-- rviz/guide.rviz shows /us/image; the remap makes its image panel follow image_topic. -->
  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find freehand_us_guide)/rviz/guide.rviz">
    <remap from="/us/image" to="$(arg image_topic)"/>
  </node>
</launch>
