"""
Launch an identification run: reference generator -> plant (or actuator) -> recorder.

Usage::

    ros2 launch preisach_ff identify.launch.py config:=<params.yaml>
        [plant:=true|false] [output:=<directory or file.mcap>]

The parameters file (default the installed ``config/identify_forc.yaml``) must set
``reference_generator.publish_as: command``: the generator's signal (``forc`` or
``excitation``) goes out on ``commands`` as ``Float64MultiArray``, driving the
plant simulator -- or, with ``plant:=false``, a real actuator driver started
separately -- open loop; the recorder writes ``commands``, ``output`` and
``/diagnostics`` to an MCAP file for ``preisach-ff identify``.  The arguments
are checked before any node starts (:func:`preisach_ff.app.launch_support.identify_plan`);
the launch ends by itself when the generator has published the whole run, and removes
the recorder's parameters file it wrote.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, \
    RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnShutdown
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from preisach_ff.app import launch_support


def _shutdown(reason):
    """Return the actions that end the launch for ``reason``."""
    return [EmitEvent(event=Shutdown(reason=reason))]


def _nodes(context, declared):
    """Check the arguments (raising before anything runs); return the nodes and handlers."""
    launch_support.check_arguments('identify.launch.py', context.launch_configurations,
                                   declared)
    scratch = launch_support.Scratch()     # the recorder's section, removed at shutdown
    plan = launch_support.identify_plan(*(LaunchConfiguration(name).perform(context)
                                          for name in ('config', 'plant', 'output')),
                                        scratch=scratch)
    nodes = [Node(package='preisach_ff', executable=name, name=name, output='screen',
                  parameters=parameters) for name, parameters in plan]
    return nodes + [RegisterEventHandler(OnProcessExit(
        target_action=node, on_exit=launch_support.exit_handler(name, _shutdown)))
        for (name, _), node in zip(plan, nodes)] + [
        RegisterEventHandler(OnShutdown(on_shutdown=scratch.remove))]


def generate_launch_description():
    """Return the launch description of an identification run."""
    default = os.path.join(get_package_share_directory('preisach_ff'), 'config',
                           'identify_forc.yaml')
    arguments = [
        DeclareLaunchArgument('config', default_value=default,
                              description='ROS 2 parameters file with publish_as: command'),
        DeclareLaunchArgument('plant', default_value='true',
                              description='start the plant simulator (false: a real '
                              'actuator driver answers on output)'),
        DeclareLaunchArgument('output', default_value='.',
                              description='recorder output file or directory'),
    ]
    # the declared arguments are the known ones: any other name:= fails the launch
    return LaunchDescription(arguments + [
        OpaqueFunction(function=_nodes, args=[[a.name for a in arguments]])])
