<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hilc_experiment</name>
  <version>0.2.0</version>
  <description>hilc experiment tooling: trial orchestration, the paper's experiment and its report, bag replay through the learner, the benchmark harness.</description>
  <maintainer email="maintainers@hilc.invalid">hilc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>hilc_core</exec_depend>
  <exec_depend>hilc_ros</exec_depend>
  <exec_depend>joint_sim</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
