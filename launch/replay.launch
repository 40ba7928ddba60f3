<?xml version="1.0"?>
<!--
  Replay a recorded bag through processing and the cloud filter, on the bag's clock
  (rosbag play publishing /clock, /use_sim_time true).  No driver: the taps carry their own
  frequency, phase shifts, intrinsics and source offset.

    roslaunch politof_node replay.launch bag:=/data/fog_run.bag
    roslaunch politof_node replay.launch bag:=/data/fog_run.bag method:=cross rate:=0.5

  The bag's /<ns>/taps feed /<ns>/processing; its /tf_static, /<ns>/camera_info and
  /<ns>/joint_states are replayed as recorded.  Other recorded topics that processing also
  publishes (e.g. a live /<ns>/depth/image recorded with extra_topics) are renamed away by
  `remap_recorded_outputs` so they do not mix with the new outputs.
-->
<launch>
  <!-- the bag to play -->
  <arg name="bag"/>
  <!-- namespace the bag was recorded in -->
  <arg name="ns" default="camera"/>
  <!-- playback speed factor, start offset into the bag [s], delay before playing [s] -->
  <arg name="rate" default="1.0"/>
  <arg name="start" default="0.0"/>
  <arg name="delay" default="2.0"/>
  <!-- loop the bag -->
  <arg name="loop" default="false"/>
  <!-- depth method and config files as in politof.launch ('robust' for recordings of real
       fog, with the calibration of the recording's setup) -->
  <arg name="method" default="polarimetric"/>
  <arg name="calibration" default="$(find politof_node)/config/calibration.yaml"/>
  <arg name="processing" default="$(find politof_node)/config/processing.yaml"/>
  <arg name="processing_node_config" default="$(find politof_node)/config/processing_node.yaml"/>
  <arg name="cloud" default="true"/>
  <arg name="publish_without_state" default="false"/>
  <!-- rename recorded outputs to /<ns>/recorded/... (see above) -->
  <arg name="remap_recorded_outputs" default="true"/>

  <param name="/use_sim_time" value="true"/>
  <arg name="_loop" value="$(eval '--loop' if arg('loop') else '')"/>
  <node pkg="rosbag" type="play" name="$(anon politof_play)" output="screen" required="true"
        args="--clock --rate=$(arg rate) --start=$(arg start) --delay=$(arg delay) $(arg _loop) $(arg bag)">
    <remap if="$(arg remap_recorded_outputs)" from="/$(arg ns)/depth/image" to="/$(arg ns)/recorded/depth/image"/>
    <remap if="$(arg remap_recorded_outputs)" from="/$(arg ns)/depth/image_raw" to="/$(arg ns)/recorded/depth/image_raw"/>
    <remap if="$(arg remap_recorded_outputs)" from="/$(arg ns)/depth/camera_info" to="/$(arg ns)/recorded/depth/camera_info"/>
    <remap if="$(arg remap_recorded_outputs)" from="/$(arg ns)/depth/points" to="/$(arg ns)/recorded/depth/points"/>
    <remap if="$(arg remap_recorded_outputs)" from="/$(arg ns)/scattering_state" to="/$(arg ns)/recorded/scattering_state"/>
    <remap if="$(arg remap_recorded_outputs)" from="/diagnostics" to="/recorded/diagnostics"/>
  </node>

  <include file="$(find politof_node)/launch/politof.launch">
    <arg name="ns" value="$(arg ns)"/>
    <arg name="driver" value="false"/>
    <arg name="method" value="$(arg method)"/>
    <arg name="calibration" value="$(arg calibration)"/>
    <arg name="processing" value="$(arg processing)"/>
    <arg name="processing_node_config" value="$(arg processing_node_config)"/>
    <arg name="cloud" value="$(arg cloud)"/>
    <arg name="publish_without_state" value="$(arg publish_without_state)"/>
  </include>
</launch>
