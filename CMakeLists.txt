cmake_minimum_required(VERSION 3.0.2)
project(politof_node)

find_package(catkin REQUIRED COMPONENTS
  message_generation std_msgs sensor_msgs geometry_msgs dynamic_reconfigure)

# The Python package politof_node/ (core, devices, simulator, ROS adapters).
catkin_python_setup()

file(GLOB _msg_files RELATIVE ${CMAKE_CURRENT_SOURCE_DIR}/msg ${CMAKE_CURRENT_SOURCE_DIR}/msg/*.msg)
file(GLOB _srv_files RELATIVE ${CMAKE_CURRENT_SOURCE_DIR}/srv ${CMAKE_CURRENT_SOURCE_DIR}/srv/*.srv)
if(_msg_files)
  add_message_files(FILES ${_msg_files})
endif()
if(_srv_files)
  add_service_files(FILES ${_srv_files})
endif()
if(_msg_files OR _srv_files)
  generate_messages(DEPENDENCIES std_msgs sensor_msgs geometry_msgs)
endif()

# The processing node's live parameters: politof_node.cfg.ProcessingConfig
generate_dynamic_reconfigure_options(cfg/Processing.cfg)

catkin_package(CATKIN_DEPENDS message_runtime std_msgs sensor_msgs geometry_msgs
  dynamic_reconfigure)

# Executables: each is two lines that import a module and call its main().
file(GLOB _scripts ${CMAKE_CURRENT_SOURCE_DIR}/scripts/*)
catkin_install_python(PROGRAMS ${_scripts}
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

install(DIRECTORY launch config msg
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
