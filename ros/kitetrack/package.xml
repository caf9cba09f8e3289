<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kitetrack</name>
  <version>0.1.0</version>
  <description>
    ROS 2 (Jazzy) control stack for crosswind kites: the adaptive turning-angle tracking
    controller, a simulated kite-and-tether plant, sensors, a recorder and an operator tool.
    This package puts kitetrack's programs into a colcon workspace (ros2 run kitetrack
    kite-controller, ros2 launch kitetrack kite.launch.py); their Python code is the kitetrack
    distribution, installed with pip into the Python that builds the workspace
    (docs/hardware.md, "A colcon workspace").
  </description>
  <maintainer email="kitetrack@example.org">kitetrack developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
