<?xml version="1.0"?>
<package format="3">
  <name>politof_node</name>
  <version>0.1.0</version>
  <description>
    Depth through fog and smoke with a polarimetric indirect time-of-flight camera
    (MLX75027 iToF sensor, K10CR1 polarizer rotation stage): device drivers with faithful
    emulators, the polarimetric descattering estimator, and ROS nodes that publish depth,
    confidence, scattering state and point clouds.
  </description>
  <maintainer email="dev@example.com">politof_node developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>
  <buildtool_depend condition="$ROS_PYTHON_VERSION == 3">python3-setuptools</buildtool_depend>

  <build_depend>message_generation</build_depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <exec_depend>message_runtime</exec_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>diagnostic_updater</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numpy</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-scipy</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numba</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-yaml</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-serial</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-usb</exec_depend>

  <test_depend>rostest</test_depend>
</package>
