<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>crtk_msgs</name>
  <version>1.3.0</version>
  <description>The crtk_msgs package: the definitions of upstream crtk_msgs 1.3.0, field for field (ROS 2 only, without rclcpp)</description>
  <maintainer email="alewi@uw.edu">Andy Lewis</maintainer>
  <maintainer email="anton.deguet@jhu.edu">Anton Deguet</maintainer>
  <license>MIT</license>
  <url type="website">https://crtk-robotics.readthedocs.io/en/latest/</url>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
