"""The rig's nodes on the ground station, with config/rig.yaml.

    ros2 launch aerial_manip_ros rig.launch.py [namespace:=NS] [mocap_pose_topic:=TOPIC]

Start the MOCAP driver first, e.g. `ros2 launch vrpn_mocap client.launch.yaml server:=<Motive
host>`: vrpn_mocap publishes /vrpn_mocap/<rigid body>/pose, remapped here to the MOCAP node's
mocap/pose. The UAV controller talks to PX4 on the serial link of rig.yaml (link.url), the arm
controller to the OpenCR (bus.port). Arm and fly with the services arm and start_mission
(std_srvs/Trigger); land and kill stop the flight.
"""

# LaunchDescription from its module: ruff sorts a bare `launch` as this package's launch/
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    params = os.path.join(get_package_share_directory('aerial_manip_ros'), 'config', 'rig.yaml')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node and topic'),
        DeclareLaunchArgument('mocap_pose_topic', default_value='/vrpn_mocap/hexarotor/pose',
                              description="the MOCAP driver's PoseStamped topic of the vehicle's "
                                          'rigid body'),
        Node(package='aerial_manip_ros', executable='mocap', name='mocap', namespace=namespace,
             parameters=[params], output='screen',
             remappings=[('mocap/pose', LaunchConfiguration('mocap_pose_topic'))]),
        Node(package='aerial_manip_ros', executable='arm_controller', name='arm_controller',
             namespace=namespace, parameters=[params], output='screen'),
        Node(package='aerial_manip_ros', executable='reference', name='reference',
             namespace=namespace, parameters=[params], output='screen'),
        Node(package='aerial_manip_ros', executable='uav_controller', name='uav_controller',
             namespace=namespace, parameters=[params], output='screen'),
    ])
