<?xml version="1.0"?>
<!--
  The whole system on emulated hardware: politof.launch with sim:=true (both devices
  sim://, one shared simulated world: the emulated stage's angle decides what the emulated
  sensor sees).  Optional recording and rviz.

    roslaunch politof_node sim.launch fog:=medium mode:=continuous
    roslaunch politof_node sim.launch record:=true bag:=/tmp/politof.bag
    roslaunch politof_node sim.launch respawn:=true     (restart processing and cloud if they die)
-->
<launch>
  <!-- namespace and camera name -->
  <arg name="ns" default="camera"/>
  <!-- simulated scene, fog density, binning (images of 640x480 / binning), noise seed,
       stage speed-up factor -->
  <arg name="scene" default="0"/>
  <arg name="fog" default="thick"/>
  <arg name="binning" default="1"/>
  <arg name="seed" default="0"/>
  <arg name="time_scale" default="20"/>
  <!-- acquisition mode (pair, continuous, sweep, list), angles, parallel refresh period
       [s], sweep ends [deg] -->
  <arg name="mode" default="pair"/>
  <arg name="angles_deg" default="[90.0, 0.0]"/>
  <arg name="parallel_every_s" default="5.0"/>
  <!-- frequency set [Hz] of a depth frame; fmod_hz > 0 (80 MHz by default, see
       politof.launch): a single frequency instead, fmod_hz:=0 runs the set -->
  <arg name="frequencies_hz" default="[80000000.0, 60000000.0, 50000000.0]"/>
  <arg name="fmod_hz" default="80000000.0"/>
  <arg name="sweep_angles_deg" default="[45.0, 135.0]"/>
  <!-- processing: state refit window in sweep mode [s], maximum state age [s] -->
  <arg name="fit_window_s" default="$(eval 12.0 if arg('mode') == 'sweep' else 0.0)"/>
  <arg name="max_state_age_s" default="60.0"/>
  <!-- processing: per-frame timeline CSV (processing_node's timing_log; '' none) -->
  <arg name="timing_log" default=""/>
  <arg name="driver_timing_log" default=""/>
  <!-- capture rate limit [Hz]; 0 = as fast as the emulated devices go -->
  <arg name="rate_hz" default="0.0"/>
  <!-- calibration file (default the package's config/calibration.yaml) -->
  <arg name="calibration" default="$(find politof_node)/config/calibration.yaml"/>
  <!-- estimator settings file (default the package's config/processing.yaml) -->
  <arg name="processing" default="$(find politof_node)/config/processing.yaml"/>
  <!-- depth method (polarimetric or a baseline) -->
  <arg name="method" default="polarimetric"/>
  <!-- run the cloud filter -->
  <arg name="cloud" default="true"/>
  <!-- record the raw topics into `bag` (see record.launch) -->
  <arg name="record" default="false"/>
  <arg name="bag" default="$(env HOME)/politof.bag"/>
  <!-- start rviz with rviz/politof.rviz (needs a display) -->
  <arg name="rviz" default="false"/>
  <!-- crash recovery (politof.launch): restart the processing node and the cloud filter
       when they die; respawn_driver: the driver too -->
  <arg name="respawn" default="false"/>
  <arg name="respawn_driver" default="false"/>

  <include file="$(find politof_node)/launch/politof.launch">
    <arg name="ns" value="$(arg ns)"/>
    <arg name="sim" value="true"/>
    <arg name="scene" value="$(arg scene)"/>
    <arg name="fog" value="$(arg fog)"/>
    <arg name="binning" value="$(arg binning)"/>
    <arg name="seed" value="$(arg seed)"/>
    <arg name="time_scale" value="$(arg time_scale)"/>
    <arg name="mode" value="$(arg mode)"/>
    <arg name="angles_deg" value="$(arg angles_deg)"/>
    <arg name="parallel_every_s" value="$(arg parallel_every_s)"/>
    <arg name="frequencies_hz" value="$(arg frequencies_hz)"/>
    <arg name="fmod_hz" value="$(arg fmod_hz)"/>
    <arg name="sweep_angles_deg" value="$(arg sweep_angles_deg)"/>
    <arg name="fit_window_s" value="$(arg fit_window_s)"/>
    <arg name="max_state_age_s" value="$(arg max_state_age_s)"/>
    <arg name="timing_log" value="$(arg timing_log)"/>
    <arg name="driver_timing_log" value="$(arg driver_timing_log)"/>
    <arg name="rate_hz" value="$(arg rate_hz)"/>
    <arg name="method" value="$(arg method)"/>
    <arg name="calibration" value="$(arg calibration)"/>
    <arg name="processing" value="$(arg processing)"/>
    <arg name="cloud" value="$(arg cloud)"/>
    <arg name="respawn" value="$(arg respawn)"/>
    <arg name="respawn_driver" value="$(arg respawn_driver)"/>
  </include>
  <include if="$(arg record)" file="$(find politof_node)/launch/record.launch">
    <arg name="ns" value="$(arg ns)"/>
    <arg name="bag" value="$(arg bag)"/>
  </include>
  <include if="$(arg rviz)" file="$(find politof_node)/launch/view.launch">
    <arg name="ns" value="$(arg ns)"/>
  </include>
</launch>
