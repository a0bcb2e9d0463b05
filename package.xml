<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>aerial_manip_ros</name>
  <version>0.1.0</version>
  <description>
    Aerial manipulator (PX4 hexarotor with a 3-DOF Dynamixel arm): the task-priority
    controller of Liu et al., IEEE Access 2024, its ROS 2 nodes and a MuJoCo digital twin.
  </description>
  <maintainer email="maintainers@example.com">aerial_manip_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- /tf (world → base_link from the mocap node) and the robot in RViz -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/*.launch.py (`ros2 launch aerial_manip_ros twin.launch.py`) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!--
    Not in rosdep for Jazzy; installed from PyPI (see requirements.txt), on the rig with
    `pip install mujoco pymavlink dynamixel-sdk`:
      mujoco        - the digital twin
      pymavlink     - MAVLink link to the PX4 flight controller
      dynamixel_sdk - the arm's Dynamixel servos
  -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
