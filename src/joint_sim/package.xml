<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>joint_sim</name>
  <version>0.2.0</version>
  <description>Nonlinear simulator of an elastic (harmonic-drive) joint with motor and load encoders, as a library and a ROS 2 node.</description>
  <maintainer email="maintainers@hilc.invalid">hilc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>hilc_core</exec_depend>
  <exec_depend>hilc_ros</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
