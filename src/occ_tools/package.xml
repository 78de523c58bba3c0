<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>occ_tools</name>
  <version>0.1.0</version>
  <description>Offline tools: occ_replay (sequences to MCAP bags, playback), occ_synth, occ_mocap (run, eval, demo, benchmarks).</description>
  <maintainer email="occ-mocap@example.invalid">occ-mocap developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>
  <exec_depend>occ_msgs_py</exec_depend>
  <exec_depend>occ_fusion</exec_depend>
  <exec_depend>skeleton_ik</exec_depend>
  <exec_depend>blob_tracker</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
