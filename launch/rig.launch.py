"""The rig's nodes on the ground station, with config/rig.yaml.

    ros2 launch aerial_manip_ros rig.launch.py [params_file:=FILE] [namespace:=NS]
        [use_sim_time:=false] [mocap_pose_topic:=TOPIC] [autostart:=true]
        [on_controller_exit:=shutdown|respawn] [robot_state_publisher:=true] [rviz:=false]

Start the MOCAP driver first, e.g. `ros2 launch vrpn_mocap client.launch.yaml server:=<Motive
host>`: vrpn_mocap publishes /vrpn_mocap/<rigid body>/pose, remapped here to the MOCAP node's
mocap/pose. The UAV controller talks to PX4 on the serial link of the parameter file
(link.url), the arm controller to the OpenCR (bus.port). Arm and fly with the services arm and
start_mission (std_srvs/Trigger); land and kill stop the flight.

Arguments:

- ``params_file``: the ROS parameter file of every node (default: the installed rig.yaml).
- ``namespace``: of every node and topic (TF stays on /tf).
- ``use_sim_time``: passed to every node as the parameter use_sim_time.
- ``mocap_pose_topic``: the MOCAP driver's PoseStamped topic, remapped to mocap/pose.
- ``autostart``: the parameter autostart of arm_controller and uav_controller (lifecycle nodes:
  false leaves them unconfigured until told).
- ``on_controller_exit``: when uav_controller or arm_controller exits — ``shutdown`` (default)
  ends the whole launch, logging which node exited with which code: a flight without either
  controller must not go on quietly; ``respawn`` restarts it after 2 s (the bench).
- ``robot_state_publisher``: start robot_state_publisher with robot_description = the URDF
  generated from the rig section of params_file (``aerial-manip-urdf``), if that package is
  installed (one log line if not).
- ``rviz``: start rviz2 with the package's config/rviz/aerial_manip.rviz, if installed.
"""

# LaunchDescription from its module: ruff sorts a bare `launch` as this package's launch/
import os

from ament_index_python.packages import (
    PackageNotFoundError,
    get_package_prefix,
    get_package_share_directory,
)
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.conditions import IfCondition
from launch.launch_description import LaunchDescription
from launch.substitutions import EqualsSubstitution, LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'aerial_manip_ros'
CONTROLLERS = ('arm_controller', 'uav_controller')
RESPAWN_DELAY_S = 2.0
# (name, default, description, choices); params_file's default is set in
# generate_launch_description (the installed share directory)
ARGUMENTS = (
    ('params_file', None, 'ROS parameter file of every node', None),
    ('namespace', '', 'namespace of every node and topic', None),
    ('use_sim_time', 'false', 'the parameter use_sim_time of every node', None),
    ('mocap_pose_topic', '/vrpn_mocap/hexarotor/pose',
     "the MOCAP driver's PoseStamped topic of the vehicle's rigid body", None),
    ('autostart', 'true',
     'the parameter autostart of arm_controller and uav_controller (lifecycle nodes)', None),
    ('on_controller_exit', 'shutdown',
     'when uav_controller or arm_controller exits: shutdown the launch, or respawn it '
     f'({RESPAWN_DELAY_S:g} s later)', ('shutdown', 'respawn')),
    ('robot_state_publisher', 'true',
     'start robot_state_publisher with the URDF of the rig section of params_file '
     '(if installed)', None),
    ('rviz', 'false', "start rviz2 with the package's config (if installed)", None),
)


def _installed(package: str) -> bool:
    """``package`` is in the ament index (at launch time: the environment that runs it)."""
    try:
        get_package_prefix(package)
    except PackageNotFoundError:
        return False
    return True


def _on_controller_exit(node: str, event, context):
    """OnProcessExit of a controller: shut the launch down loudly, naming the node and its exit
    code (on_controller_exit:=shutdown), or say that it respawns. Nothing while the launch is
    shutting down anyway (Ctrl-C: every node exits)."""
    if context.is_shutdown:
        return None
    code = event.returncode
    if code == 0:
        # a clean stop: the node was asked to (a terminal's Ctrl-C reaches the nodes before
        # the launch itself knows it is shutting down); the rest stop too, without an alarm
        return [Shutdown(reason=f'{node} stopped')]
    if context.launch_configurations.get('on_controller_exit') == 'respawn':
        return [LogInfo(msg=f'{node} exited with code {code}: respawning in '
                            f'{RESPAWN_DELAY_S:g} s (on_controller_exit:=respawn)')]
    reason = (f'{node} exited with code {code}: shutting down the launch '
              '(on_controller_exit:=shutdown; respawn restarts it instead)')
    return [LogInfo(msg=f'!!! {reason}'), Shutdown(reason=reason)]


def _robot_state_publisher(context, namespace, use_sim_time):
    """robot_state_publisher with the URDF of params_file's rig (read as the reference node
    reads it), or one line saying why not."""
    if not _installed('robot_state_publisher'):
        return [LogInfo(msg='robot_state_publisher not installed: no robot_description, no '
                            'TF of the arm (apt install ros-jazzy-robot-state-publisher)')]
    from aerial_manip_ros.nodes.urdf_tool import urdf_from_params

    params_file = context.launch_configurations['params_file']
    urdf = urdf_from_params([params_file], 'reference',
                            context.launch_configurations.get('namespace', ''))
    return [Node(package='robot_state_publisher', executable='robot_state_publisher',
                 name='robot_state_publisher', namespace=namespace, output='screen',
                 parameters=[{'robot_description': ParameterValue(urdf, value_type=str),
                              'use_sim_time': use_sim_time}])]


def _rviz(context, namespace, use_sim_time, config):
    """rviz2 with the package's config, or one line saying why not."""
    if not _installed('rviz2'):
        return [LogInfo(msg='rviz2 not installed: not started (apt install ros-jazzy-rviz2)')]
    return [Node(package='rviz2', executable='rviz2', name='rviz2', namespace=namespace,
                 arguments=['-d', config], output='screen',
                 parameters=[{'use_sim_time': use_sim_time}])]


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    defaults = {'params_file': os.path.join(share, 'config', 'rig.yaml')}
    arguments = [DeclareLaunchArgument(name, default_value=defaults.get(name, default),
                                       description=description,
                                       **({'choices': list(choices)} if choices else {}))
                 for name, default, description, choices in ARGUMENTS]
    params = LaunchConfiguration('params_file')
    namespace = LaunchConfiguration('namespace')
    use_sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    autostart = ParameterValue(LaunchConfiguration('autostart'), value_type=bool)
    respawn = EqualsSubstitution(LaunchConfiguration('on_controller_exit'), 'respawn')
    rviz_config = os.path.join(share, 'config', 'rviz', 'aerial_manip.rviz')

    def controller(name: str) -> Node:
        return Node(package=PACKAGE, executable=name, name=name, namespace=namespace,
                    parameters=[params, {'use_sim_time': use_sim_time,
                                         'autostart': autostart}],
                    output='screen', respawn=respawn, respawn_delay=RESPAWN_DELAY_S,
                    on_exit=lambda event, context, name=name: _on_controller_exit(
                        name, event, context))

    return LaunchDescription([
        *arguments,
        Node(package=PACKAGE, executable='mocap', name='mocap', namespace=namespace,
             parameters=[params, {'use_sim_time': use_sim_time}], output='screen',
             remappings=[('mocap/pose', LaunchConfiguration('mocap_pose_topic'))]),
        controller('arm_controller'),
        Node(package=PACKAGE, executable='reference', name='reference', namespace=namespace,
             parameters=[params, {'use_sim_time': use_sim_time}], output='screen'),
        controller('uav_controller'),
        OpaqueFunction(function=_robot_state_publisher, args=[namespace, use_sim_time],
                       condition=IfCondition(LaunchConfiguration('robot_state_publisher'))),
        OpaqueFunction(function=_rviz, args=[namespace, use_sim_time, rviz_config],
                       condition=IfCondition(LaunchConfiguration('rviz'))),
    ])
