"""The rig's nodes against the MuJoCo twin on this machine, with config/twin.yaml.

    ros2 launch aerial_manip_ros twin.launch.py [namespace:=NS]

The twin stands in for the hardware: it serves MAVLink on UDP 14550 (loopback) and the arm bus
on the pseudo-terminal /tmp/aerial_manip_ros/ttyDXL, the endpoints that twin.yaml gives the UAV
and arm controllers, and publishes mocap/pose itself. Two such graphs on one machine would
share those endpoints: for side-by-side runs use `aerial-manip-bringup`, which moves them to
private ones. Arm and fly with the services arm and start_mission (std_srvs/Trigger).
"""

# LaunchDescription from its module: ruff sorts a bare `launch` as this package's launch/
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    params = os.path.join(get_package_share_directory('aerial_manip_ros'), 'config', 'twin.yaml')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node and topic'),
        # the hardware's stand-in first; the arm controller waits for its bus (port_wait_s)
        Node(package='aerial_manip_ros', executable='twin', name='twin',
             namespace=namespace, parameters=[params], output='screen'),
        Node(package='aerial_manip_ros', executable='mocap', name='mocap',
             namespace=namespace, parameters=[params], output='screen'),
        Node(package='aerial_manip_ros', executable='arm_controller', name='arm_controller',
             namespace=namespace, parameters=[params], output='screen'),
        Node(package='aerial_manip_ros', executable='reference', name='reference',
             namespace=namespace, parameters=[params], output='screen'),
        Node(package='aerial_manip_ros', executable='uav_controller', name='uav_controller',
             namespace=namespace, parameters=[params], output='screen'),
    ])
