<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ffsm_graph</name>
  <version>0.1.0</version>
  <description>Graph glue for ffsm-nmpc: topic names, QoS, message conversion, parameter specs, launcher, recorder, bag tools, evaluation, scenarios, ./ffsm CLI.</description>
  <maintainer email="maintainers@ffsm-nmpc.invalid">ffsm-nmpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 client library, message packages (imported, or recorded by type name) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- launch files (share/ffsm_graph/launch; the start signal uses ros2 topic pub) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>ros2topic</exec_depend>
  <!-- Python libraries: rosdistro keys where rosdistro has one, else the pip keys of ros2_ws/rosdep.yaml -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>casadi-pip</exec_depend>
  <!-- this workspace. ffsm_sim, ffsm_nmpc_node, virtual_leader and obstacle_node are imported too, but only
       inside functions (scenario validation, ./ffsm run / bench / campaign): they depend on ffsm_graph, and
       colcon refuses a dependency cycle. Build the whole workspace (tests/test_manifests.py checks this). -->
  <exec_depend>ffsm_model</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
