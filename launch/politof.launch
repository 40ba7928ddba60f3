<?xml version="1.0"?>
<!--
  The polarimetric ToF camera: driver (K10CR1 stage + MLX75027 sensor), processing
  (descattered depth, point cloud, scattering state) and the open3d cloud filter, all in the
  namespace `ns`.  Topic names are relative, so everything lands under /<ns>/:

    /<ns>/taps                  politof_node/PolarTaps      raw taps (driver)
    /<ns>/camera_info           sensor_msgs/CameraInfo      (driver)
    /<ns>/joint_states          sensor_msgs/JointState      polarizer angle (driver)
    /<ns>/depth/image           sensor_msgs/Image 32FC1 m   (processing)
    /<ns>/depth/image_raw       sensor_msgs/Image 16UC1 mm  (processing)
    /<ns>/depth/camera_info     sensor_msgs/CameraInfo      (processing)
    /<ns>/depth/points          sensor_msgs/PointCloud2     organized (processing)
    /<ns>/amplitude/image, confidence/image, backscatter/amplitude, backscatter/phase,
    /<ns>/flags/image, dehazed/image, scattering_state      (processing)
    /<ns>/points_filtered       sensor_msgs/PointCloud2     (cloud)
    /tf_static                  <ns>_link -> <ns>_optical_frame (driver)
    /diagnostics                every node

  Hardware:   roslaunch politof_node politof.launch sim:=false
                  stage_url:=serial://55000123 sensor_url:=usb://...
              with the udev rules (sudo bash tools/install_udev.sh):
                  hw_stage_url:=serial:///dev/politof_stage hw_sensor_url:=usb://1209:0001/SERIAL
  Emulated:   roslaunch politof_node politof.launch            (sim:=true is the default)
-->
<launch>
  <!-- namespace of every node and topic; also the camera name: frames <ns>_link and
       <ns>_optical_frame -->
  <arg name="ns" default="camera"/>
  <!-- true: emulated devices (sim:// URLs, one shared simulated world named after ns);
       false: the hardware URLs below -->
  <arg name="sim" default="true"/>
  <!-- simulated world (sim:=true only): scene index, fog density (none, thin, medium,
       thick or a sigma_t in 1/m), noise seed, stage speed-up factor -->
  <arg name="scene" default="0"/>
  <arg name="fog" default="thick"/>
  <arg name="seed" default="0"/>
  <!-- sensor binning 1, 2, 4 or 8: images of 640x480 / binning (the simulated world is
       rendered at that size) -->
  <arg name="binning" default="1"/>
  <arg name="time_scale" default="20"/>
  <!-- hardware URLs (sim:=false): the K10CR1 by USB serial number (or a path:
       serial:///dev/politof_stage with udev/99-politof.rules), the sensor's USB bridge -->
  <arg name="hw_stage_url" default="serial://55000123"/>
  <arg name="hw_sensor_url" default="usb://"/>
  <!-- explicit device URLs; empty = chosen by `sim` from the args above -->
  <arg name="stage_url" default=""/>
  <arg name="sensor_url" default=""/>
  <!-- acquisition: 'pair' (alternate the angles), 'continuous' (cross frames at the sensor
       rate, a parallel frame every parallel_every_s), 'sweep' (the stage turns without
       stopping between sweep_angles_deg while the sensor streams), 'list' (cycle through
       angles_deg); continuous and sweep stream during every stage move -->
  <arg name="mode" default="pair"/>
  <arg name="angles_deg" default="[90.0, 0.0]"/>
  <arg name="parallel_every_s" default="5.0"/>
  <!-- frequency set of a depth frame [Hz] (2-4, captured in turn at each polarizer state,
       the driver's default); fmod_hz > 0: a single frequency instead.  The processing node
       descatters each frame at its own frequency and does not unwrap a set yet, so the
       launch files run one frequency, 80 MHz, unless fmod_hz:=0 is given -->
  <arg name="frequencies_hz" default="[80000000.0, 60000000.0, 50000000.0]"/>
  <arg name="sweep_angles_deg" default="[45.0, 135.0]"/>
  <!-- processing: refit the state from the angles of the last fit_window_s seconds every
       refit_every_s (default: in sweep mode only); a state older than max_state_age_s gives
       plain depth flagged not descattered -->
  <arg name="fit_window_s" default="$(eval 12.0 if arg('mode') == 'sweep' else 0.0)"/>
  <arg name="refit_every_s" default="5.0"/>
  <arg name="max_state_age_s" default="60.0"/>
  <!-- processing: a CSV line per published frame with its timeline (processing_node's
       timing_log; the main job reads it to tell where a gap between depth frames began);
       '' keeps the one of processing_node_config -->
  <arg name="timing_log" default=""/>
  <!-- driver: a CSV line per published capture (driver_node's timing_log) -->
  <arg name="driver_timing_log" default=""/>
  <arg name="fmod_hz" default="80000000.0"/>
  <arg name="integration_time_us" default="300.0"/>
  <!-- capture rate limit [Hz]; 0 = as fast as the devices go -->
  <arg name="rate_hz" default="0.0"/>
  <!-- config files: driver parameters, calibration, estimator settings, intrinsics -->
  <arg name="driver_config" default="$(find politof_node)/config/driver.yaml"/>
  <arg name="calibration" default="$(find politof_node)/config/calibration.yaml"/>
  <arg name="processing" default="$(find politof_node)/config/processing.yaml"/>
  <arg name="processing_node_config" default="$(find politof_node)/config/processing_node.yaml"/>
  <arg name="camera_info_url" default="file://$(find politof_node)/config/camera_info.yaml"/>
  <!-- depth method: 'polarimetric' (the estimator), 'robust' (the estimator for real fog and
       sensor noise, docs/REALISTIC_FOG.md) or any registered baseline (politof methods).
       Default: 'polarimetric' on the emulated hardware, whose simulator follows the seed
       paper's model (thick fog 2.21 cm against robust's 5.91 cm, politof evaluate data/eval);
       'robust' on hardware: on the Monte Carlo chamber it is never worse than plain ToF, also
       without fog (fog-presence test), where 'polarimetric' is 6x worse (docs/ROS.md).
       Calibrate its constants first: politof calibrate robust. -->
  <arg name="method" default="$(eval 'polarimetric' if arg('sim') else 'robust')"/>
  <!-- start the driver / the processing node / the open3d cloud filter -->
  <arg name="driver" default="true"/>
  <arg name="processing_node" default="true"/>
  <arg name="cloud" default="true"/>
  <!-- cloud filter: voxel size [m], normals -->
  <arg name="voxel_size_m" default="0.01"/>
  <arg name="normals" default="false"/>
  <!-- allow the write_register service to write raw sensor registers (keep false on a
       shared robot: ROS 1 has no access control) -->
  <arg name="allow_register_writes" default="false"/>
  <!-- processing: publish plain cross depth before the first parallel frame -->
  <arg name="publish_without_state" default="false"/>
  <!-- crash recovery: restart the processing node and the cloud filter when they die (a
       crash, kill -9), after respawn_delay [s]; default true on hardware, false on the
       emulated hardware.  The driver survives unplugs without this and is restarted only
       with respawn_driver:=true (a driver that died is a fault to look at; a restarted one
       homes the stage again, home_on_start) -->
  <arg name="respawn" default="$(eval not arg('sim'))"/>
  <arg name="respawn_driver" default="false"/>
  <arg name="respawn_delay" default="1.0"/>

  <arg name="sim_stage_url"
       value="sim://stage?world=$(arg ns)&amp;time_scale=$(arg time_scale)"/>
  <arg name="_width" value="$(eval 640 // int(arg('binning')))"/>
  <arg name="_height" value="$(eval 480 // int(arg('binning')))"/>
  <arg name="sim_sensor_url"
       value="sim://sensor?world=$(arg ns)&amp;scene=$(arg scene)&amp;fog=$(arg fog)&amp;width=$(arg _width)&amp;height=$(arg _height)&amp;seed=$(arg seed)"/>
  <arg name="_stage_url"
       value="$(eval arg('stage_url') or (arg('sim_stage_url') if arg('sim') else arg('hw_stage_url')))"/>
  <arg name="_sensor_url"
       value="$(eval arg('sensor_url') or (arg('sim_sensor_url') if arg('sim') else arg('hw_sensor_url')))"/>

  <group ns="$(arg ns)">
    <node if="$(arg driver)" pkg="politof_node" type="driver_node" name="driver"
          output="screen" respawn="$(arg respawn_driver)"
          respawn_delay="$(arg respawn_delay)" required="false">
      <rosparam command="load" file="$(arg driver_config)"/>
      <param name="stage_url" value="$(arg _stage_url)"/>
      <param name="sensor_url" value="$(arg _sensor_url)"/>
      <param name="camera_name" value="$(arg ns)"/>
      <param name="camera_info_url" value="$(arg camera_info_url)"/>
      <param name="calibration_file" value="$(arg calibration)"/>
      <param name="mode" value="$(arg mode)"/>
      <rosparam param="angles_deg" subst_value="true">$(arg angles_deg)</rosparam>
      <rosparam param="sweep_angles_deg" subst_value="true">$(arg sweep_angles_deg)</rosparam>
      <param name="parallel_every_s" value="$(arg parallel_every_s)"/>
      <param name="fmod_hz" value="$(arg fmod_hz)"/>
      <rosparam param="frequencies_hz" subst_value="true">$(arg frequencies_hz)</rosparam>
      <param name="integration_time_us" value="$(arg integration_time_us)"/>
      <param name="binning" value="$(arg binning)"/>
      <param name="rate_hz" value="$(arg rate_hz)"/>
      <param name="allow_register_writes" value="$(arg allow_register_writes)"/>
      <param if="$(eval arg('driver_timing_log') != '')" name="timing_log"
             value="$(arg driver_timing_log)"/>
    </node>

    <!-- clear_params: a new launch starts from these values, not from those tuned live
         (dynamic_reconfigure) in an earlier one; a respawn keeps the tuned ones -->
    <node if="$(arg processing_node)" pkg="politof_node" type="processing_node"
          name="processing" output="screen" respawn="$(arg respawn)"
          respawn_delay="$(arg respawn_delay)" clear_params="true">
      <rosparam command="load" file="$(arg processing_node_config)"/>
      <param name="method" value="$(arg method)"/>
      <param name="calibration_file" value="$(arg calibration)"/>
      <param name="processing_file" value="$(arg processing)"/>
      <param name="publish_without_state" value="$(arg publish_without_state)"/>
      <param name="fit_window_s" value="$(arg fit_window_s)"/>
      <param name="refit_every_s" value="$(arg refit_every_s)"/>
      <param name="max_state_age_s" value="$(arg max_state_age_s)"/>
      <param if="$(eval arg('timing_log') != '')" name="timing_log"
             value="$(arg timing_log)"/>
    </node>

    <!-- cloud_node reads depth/points and writes points_filtered (both relative) -->
    <node if="$(arg cloud)" pkg="politof_node" type="cloud_node" name="cloud"
          output="screen" respawn="$(arg respawn)" respawn_delay="$(arg respawn_delay)">
      <param name="voxel_size_m" value="$(arg voxel_size_m)"/>
      <param name="normals" value="$(arg normals)"/>
    </node>
  </group>
</launch>
