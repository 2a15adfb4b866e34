<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ffsm_interfaces</name>
  <version>0.1.0</version>
  <description>The ROS contract of ffsm-nmpc: topic names and QoS, CDR encoders/decoders, message conversion, /nmpc/step_info labels and codes, ROS parameter declaration, the spin loop, input admission, stop signals, node entry.</description>
  <maintainer email="maintainers@ffsm-nmpc.invalid">ffsm-nmpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 client library and message packages -->
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <!-- Python libraries: rosdistro keys where rosdistro has one, else the pip keys of ros2_ws/rosdep.yaml -->
  <exec_depend>python3-numpy</exec_depend>
  <!-- this workspace (only packages below this one: tests/test_layers.py) -->
  <exec_depend>ffsm_model</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
