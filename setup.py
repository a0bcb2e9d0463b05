from glob import glob

from setuptools import find_packages, setup

package_name = 'aerial_manip_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['twin/models/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/config/scenarios', sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/config/rviz', sorted(glob('config/rviz/*.rviz'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='aerial_manip_ros maintainers',
    maintainer_email='maintainers@example.com',
    description='Aerial manipulator (PX4 hexarotor + 3-DOF arm): controller, ROS 2 nodes, '
    'MuJoCo twin.',
    license='Apache-2.0',
    # colcon test runs pytest (not unittest) when a test extra names it: setuptools >= 72
    # ignores tests_require, the key colcon used to read.
    extras_require={'test': ['pytest']},
    entry_points={
        # setup.cfg puts them in lib/aerial_manip_ros/, where `ros2 run` and launch_ros look.
        # The node processes start through aerial_manip_ros.entry: a stop signal is recorded
        # from the first instant, before the node's module (rclpy, numpy, MuJoCo) is imported.
        'console_scripts': [
            'aerial-manip-sim = aerial_manip_ros.twin.cli:main',
            'aerial-manip-bringup = aerial_manip_ros.nodes.bringup:main',
            'mocap = aerial_manip_ros.entry:mocap',
            'reference = aerial_manip_ros.entry:reference',
            'uav_controller = aerial_manip_ros.entry:uav_controller',
            'arm_controller = aerial_manip_ros.entry:arm_controller',
            'twin = aerial_manip_ros.entry:twin',
            'aerial-manip-record = aerial_manip_ros.entry:record',
            'aerial-manip-play = aerial_manip_ros.entry:play',
            'aerial-manip-report = aerial_manip_ros.bags.report:main',
            'aerial-manip-evaluate = aerial_manip_ros.bags.evaluator:main',
            'aerial-manip-urdf = aerial_manip_ros.nodes.urdf_tool:main',
            'aerial-manip-faults = aerial_manip_ros.faults.cli:main',
            'aerial-manip-check-params = aerial_manip_ros.nodes.check_params:main',
        ],
    },
)
