<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ffsm_eval</name>
  <version>0.1.0</version>
  <description>Evaluation of ffsm-nmpc runs (no rclpy): bag metrics, plots, report, campaign metrics, the pure closed loop, the avoidability check.</description>
  <maintainer email="maintainers@ffsm-nmpc.invalid">ffsm-nmpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Python libraries: rosdistro keys where rosdistro has one, else the pip keys of ros2_ws/rosdep.yaml -->
  <exec_depend>casadi-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- this workspace (only packages below this one: tests/test_layers.py) -->
  <exec_depend>ffsm_interfaces</exec_depend>
  <exec_depend>ffsm_model</exec_depend>
  <exec_depend>ffsm_nmpc_node</exec_depend>
  <exec_depend>ffsm_sim</exec_depend>
  <exec_depend>obstacle_node</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
