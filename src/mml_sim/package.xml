<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mml_sim</name>
  <version>0.1.0</version>
  <description>Magneto-elastic micro-swimmer simulator (Alouges, DeSimone, Giraldi, Zoppello): physics core, swimmer node, MCAP recorder, paper reproduction.</description>
  <maintainer email="mml@example.org">mml team</maintainer>
  <license>Apache-2.0</license>

  <!-- the compiled Newton kernel (mml_sim/model/_kernel.c): a C compiler and Python's headers -->
  <build_depend>python3-dev</build_depend>
  <exec_depend>mml_msgs_py</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- mcap and zstandard come from PyPI (pinned in requirements.txt); rosdep skips these keys -->
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
