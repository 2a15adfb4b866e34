<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ffsm_recorder</name>
  <version>0.1.0</version>
  <description>Recorder of ffsm-nmpc (MCAP bags, /tf from the states), bag tools, Foxglove bridge.</description>
  <maintainer email="maintainers@ffsm-nmpc.invalid">ffsm-nmpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 client library and message packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- Python libraries: rosdistro keys where rosdistro has one, else the pip keys of ros2_ws/rosdep.yaml -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- this workspace (only packages below this one: tests/test_layers.py) -->
  <exec_depend>ffsm_interfaces</exec_depend>
  <exec_depend>ffsm_model</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
