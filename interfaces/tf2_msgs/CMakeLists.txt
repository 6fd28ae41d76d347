# tf2_msgs: the interfaces of ros2/geometry2's tf2_msgs (branch jazzy, 0.36.4), copied field for
# field (type hashes equal Jazzy's), for /tf and /tf_static where no ROS install provides them.
# Upstream's linter tests and ros1_bridge mapping are left out. Built by colcon (a lab's ROS
# install, which has its own tf2_msgs: skip this one there) or by ros_ws/setup.sh through
# scikit-build-core against the PyPI wheels (interfaces/README.md).
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs VERSION 0.36.4)

include("${CMAKE_CURRENT_LIST_DIR}/../cmake/ros_wheels.cmake" OPTIONAL)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  "action/LookupTransform.action"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_package()
