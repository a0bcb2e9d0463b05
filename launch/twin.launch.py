"""The rig's nodes against the MuJoCo twin on this machine, with config/twin.yaml.

    ros2 launch aerial_manip_ros twin.launch.py [namespace:=NS] [rviz:=true] [autostart:=true]
        [use_sim_time:=false] [on_controller_exit:=shutdown|respawn]
        [robot_state_publisher:=true] [params_file:=FILE]

The twin stands in for the hardware: it serves MAVLink on UDP 6550 (loopback; chosen off PX4's
14550/14540 and QGroundControl's 14550, so a real GCS or SITL on this machine is not disturbed)
and the arm bus on the pseudo-terminal /tmp/aerial_manip_ros/ttyDXL, the endpoints that
twin.yaml gives the UAV and arm controllers, and publishes mocap/pose itself. The rig's nodes
come from rig.launch.py, included with this parameter file and mocap_pose_topic:=mocap/pose;
every other argument is forwarded to it (see its docstring). Two such graphs on one machine
would share those endpoints: for side-by-side runs use `aerial-manip-bringup`, which moves them
to private ones. Arm and fly with the services arm and start_mission (std_srvs/Trigger).
"""

# LaunchDescription from its module: ruff sorts a bare `launch` as this package's launch/
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description import LaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'aerial_manip_ros'
# (name, default, description, choices), forwarded to rig.launch.py; params_file's default is
# set in generate_launch_description (the installed share directory)
FORWARDED = (
    ('params_file', None, 'ROS parameter file of the twin and of every node', None),
    ('namespace', '', 'namespace of every node and topic', None),
    ('use_sim_time', 'false', 'the parameter use_sim_time of every node', None),
    ('autostart', 'true',
     'the parameter autostart of arm_controller and uav_controller (lifecycle nodes)', None),
    ('on_controller_exit', 'shutdown',
     'when uav_controller or arm_controller exits: shutdown the launch, or respawn it',
     ('shutdown', 'respawn')),
    ('robot_state_publisher', 'true',
     'start robot_state_publisher with the URDF of the rig section of params_file '
     '(if installed)', None),
    ('rviz', 'false', "start rviz2 with the package's config (if installed)", None),
)
MOCAP_POSE_TOPIC = 'mocap/pose'  # the twin publishes the MOCAP node's input itself


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    defaults = {'params_file': os.path.join(share, 'config', 'twin.yaml')}
    arguments = [DeclareLaunchArgument(name, default_value=defaults.get(name, default),
                                       description=description,
                                       **({'choices': list(choices)} if choices else {}))
                 for name, default, description, choices in FORWARDED]
    forwarded = {name: LaunchConfiguration(name) for name, *_ in FORWARDED}
    return LaunchDescription([
        *arguments,
        # the hardware's stand-in first; the arm controller waits for its bus (port_wait_s)
        Node(package=PACKAGE, executable='twin', name='twin',
             namespace=LaunchConfiguration('namespace'),
             parameters=[LaunchConfiguration('params_file'), {
                 'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                                value_type=bool)}],
             output='screen'),
        IncludeLaunchDescription(
            PythonLaunchDescriptionSource(os.path.join(share, 'launch', 'rig.launch.py')),
            launch_arguments={**forwarded, 'mocap_pose_topic': MOCAP_POSE_TOPIC}.items()),
    ])
