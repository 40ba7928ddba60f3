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
  <build_depend condition="$ROS_PYTHON_VERSION == 3">python3-catkin-pkg</build_depend>

  <!-- Every run dependency by its rosdep key (ros/rosdistro rosdep/base.yaml, python.yaml),
       so that rosdep (install from the source paths) sets up a fresh robot; what
       has no key is in the README's install section. -->
  <build_depend>message_generation</build_depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <!-- cfg/Processing.cfg: generated at build time, the server at run time -->
  <depend>dynamic_reconfigure</depend>

  <exec_depend>message_runtime</exec_depend>
  <exec_depend>genpy</exec_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>roslaunch</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>diagnostic_updater</exec_depend>
  <!-- view.launch -->
  <exec_depend>rviz</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numpy</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-scipy</exec_depend>
  <!-- the key resolves on Debian and on Ubuntu bionic/focal only (README) -->
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numba</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-opencv</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-yaml</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-serial</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-usb</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-matplotlib</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-tqdm</exec_depend>
  <!-- open3d has no system package key, only this pip one (README) -->
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-open3d-pip</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>tf2_msgs</test_depend>
  <test_depend condition="$ROS_PYTHON_VERSION == 3">python3-pytest</test_depend>
</package>
