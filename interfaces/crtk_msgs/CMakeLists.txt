# crtk_msgs, the CRTK interface package: the definitions of upstream crtk_msgs 1.3.0
# (collaborative-robotics/crtk_msgs), copied field for field so that the type hashes equal those
# of a lab's installed crtk_msgs. Upstream's ROS 1 branch and its rclcpp dependency are left
# out: an interface package needs neither. Built by colcon (a lab's ROS install) or by
# ros_ws/setup.sh through scikit-build-core against the PyPI wheels (interfaces/README.md).
cmake_minimum_required(VERSION 3.16)
project(crtk_msgs VERSION 1.3.0)

include("${CMAKE_CURRENT_LIST_DIR}/../cmake/ros_wheels.cmake" OPTIONAL)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/OperatingState.msg
  msg/StringStamped.msg
  msg/CartesianImpedanceHalfPlaneGains.msg
  msg/CartesianImpedance.msg
  msg/CartesianState.msg
  msg/SetpointMode.msg
  msg/CartesianServo.msg
  msg/JointServo.msg
  srv/TriggerOperatingState.srv
  srv/QueryForwardKinematics.srv
  srv/QueryInverseKinematics.srv
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_package()
