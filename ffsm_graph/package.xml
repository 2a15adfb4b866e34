<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ffsm_graph</name>
  <version>0.1.0</version>
  <description>The graph of ffsm-nmpc: scenarios, launcher, ROS domains, golden runs, topic and parameter tools, campaigns, launch files, the ./ffsm CLI.</description>
  <maintainer email="maintainers@ffsm-nmpc.invalid">ffsm-nmpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 client library, message packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- launch files (share/ffsm_graph/launch; the start signal uses ros2 topic pub) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>ros2topic</exec_depend>
  <!-- Python libraries: rosdistro keys where rosdistro has one, else the pip keys of ros2_ws/rosdep.yaml -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <!-- this workspace (only packages below this one: tests/test_layers.py) -->
  <exec_depend>ffsm_model</exec_depend>
  <exec_depend>ffsm_interfaces</exec_depend>
  <exec_depend>ffsm_sim</exec_depend>
  <exec_depend>ffsm_nmpc_node</exec_depend>
  <exec_depend>virtual_leader</exec_depend>
  <exec_depend>obstacle_node</exec_depend>
  <exec_depend>ffsm_recorder</exec_depend>
  <exec_depend>ffsm_eval</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
