<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bee_tools</name>
  <version>0.1.0</version>
  <description>Lab tools without the ros2 CLI (topic list/echo/hz, service call, bag info, preflight) and the Foxglove WebSocket bridge.</description>
  <maintainer email="beeflight@example.org">beeflight</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>bee_msgs</exec_depend>
  <exec_depend>bee_common</exec_depend>
  <exec_depend>bee_record</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- from PyPI (pinned in requirements.txt, no rosdep keys): mcap (bag info), foxglove-sdk (the bridge);
       websockets and mcap-ros2-support only for the tests -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
