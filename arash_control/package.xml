<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>arash_control</name>
  <version>0.1.0</version>
  <description>Controllers (inverse dynamics, Slotine-Li) and trajectories of the ARASH:ASiST console.</description>
  <maintainer email="arash-console@example.org">arash-console developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every package the Python code imports (test/integration/test_package_dependencies.py checks it). -->
  <exec_depend>arash_dynamics</exec_depend>
  <exec_depend>arash_driver</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>crtk_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip: rosbags (0.11, pinned in ros_ws/requirements.txt; the session bags: arash_control.session)
       is not declared as an exec_depend: no rosdep key for it is relied on here. -->
  <!-- pip: foxglove-sdk (ros_ws/foxglove.sh, arash_control.foxglove_bridge; imported as foxglove):
       no rosdep key (ros-jazzy-foxglove-bridge is the C++ bridge, not this SDK). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
