"""
Launch the closed loop: plant simulator, compensator, recorder, reference generator.

Usage::

    ros2 launch preisach_ff closed_loop.launch.py [config:=<params.yaml>]
        [record:=true|false] [output:=<dir or .mcap>]

All nodes read the same ROS 2 parameters file (default the installed
``share/preisach_ff/config/demo.yaml``).  The reference generator publishes one
run and exits with status 0 ("reference complete: N samples"); that ends the
launch (the other nodes are stopped with SIGINT).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Return the launch description of the closed loop."""
    default_config = os.path.join(
        get_package_share_directory('preisach_ff'), 'config', 'demo.yaml')
    config = LaunchConfiguration('config')
    record = LaunchConfiguration('record')
    output = LaunchConfiguration('output')

    plant = Node(package='preisach_ff', executable='plant_simulator',
                 name='plant_simulator', parameters=[config], output='screen')
    compensator = Node(package='preisach_ff', executable='compensator',
                       name='compensator', parameters=[config], output='screen')
    recorder = Node(package='preisach_ff', executable='recorder', name='recorder',
                    parameters=[{'output': output, 'experiment': config}], output='screen',
                    condition=IfCondition(record))
    generator = Node(package='preisach_ff', executable='reference_generator',
                     name='reference_generator', parameters=[config], output='screen')
    done = RegisterEventHandler(OnProcessExit(
        target_action=generator,
        on_exit=[EmitEvent(event=Shutdown(reason='reference complete'))]))

    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default_config,
                              description='ROS 2 parameters file of the three nodes'),
        DeclareLaunchArgument('record', default_value='true',
                              description='start the MCAP recorder'),
        DeclareLaunchArgument('output', default_value='.',
                              description='recorder output file or directory'),
        plant, compensator, recorder, generator, done,
    ])
