<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>policies</name>
  <version>0.1.0</version>
  <description>How a robot decides, without ROS: Algorithm 1 affordances, heuristics, and the Policy interface.</description>
  <maintainer email="maintainers@example.com">afford maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sim_node</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-pettingzoo-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
