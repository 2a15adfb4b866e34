<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ffsm_nmpc_node</name>
  <version>0.1.0</version>
  <description>NMPC controller node: QP with velocity dampers, CF detection and reference predictor.</description>
  <maintainer email="maintainers@ffsm-nmpc.invalid">ffsm-nmpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-osqp-pip</exec_depend>
  <exec_depend>python3-daqp-pip</exec_depend>
  <exec_depend>python3-piqp-pip</exec_depend>
  <exec_depend>ffsm_model</exec_depend>
  <exec_depend>ffsm_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
