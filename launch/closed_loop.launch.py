"""
Launch the closed loop: the compensator and its test bench.

Usage::

    ros2 launch preisach_ff closed_loop.launch.py [config:=<params.yaml>]
        [model:=<identified.yaml>] [record:=true|false] [output:=<directory or file.mcap>]
        [identifier:=false|true] [managed:=false|true] [respawn:=false|true]

Two processes: ``compensator`` and ``test_bench`` (reference generator, plant
simulator and, with ``record:=true``, the recorder, composed in one process:
:mod:`preisach_ff.ros.test_bench`).  All nodes read the same ROS 2 parameters
file (default the installed ``share/preisach_ff/config/demo.yaml``).  Before any
node starts, the file is checked as ``preisach-ff simulate`` checks it (it must
exist and parse, the schema and the builders must accept it) and ``output`` must
be a directory (created if missing; the recorder writes ``run-<UTC time>.mcap``
in it) or a path ending ``.mcap``: otherwise the launch fails with the reason and
starts nothing (see :mod:`preisach_ff.app.launch_support`).  ``model:=`` (e.g. the
``identified.yaml`` of ``preisach-ff identify``) gives the compensator's model
(``density``, ``mesh``, ``mode``, ``reversible``, ``input_range``,
``output_range``, also per channel); everything else -- the loop, the plant, the
reference -- comes from ``config`` (:func:`preisach_ff.app.launch_support.check_model`).
The parameters files the launch writes for its nodes are removed at its shutdown.  The reference
generator publishes one run; once its outputs are recorded the bench exits with
status 0, and that ends the launch (the compensator is stopped with SIGINT).  A
process that exits with a non-zero status, or before the run is complete, makes
the launch fail with the reason (exit status 1).  ``identifier:=true`` adds the
online identifier to the bench's process (``test_bench --identifier``, its section
``online_identifier:`` of the file; see :mod:`preisach_ff.ros.online_identifier_node`).
``managed:=true`` runs the compensator as a lifecycle node (``managed_compensator``):
the launch configures it when its process starts and activates it once it is
inactive (launch_ros ``LifecycleNode``, ``ChangeState`` on ``OnProcessStart`` and
``OnStateTransition``); ``ros2 lifecycle set /compensator deactivate`` etc. drive it
from there (docs/closed_loop.md).  ``respawn:=true`` restarts a compensator that
exits before the run is complete (after :data:`RESPAWN_DELAY_S`), its memory restored
from its ``state_file`` (docs/restarts.md); its exit then does not end the launch.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, \
    RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnShutdown
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from preisach_ff.app import launch_support

#: Seconds before a crashed compensator is started again (``respawn:=true``).
RESPAWN_DELAY_S = 0.5


def _shutdown(reason):
    """Return the actions that end the launch for ``reason``."""
    return [EmitEvent(event=Shutdown(reason=reason))]


def _nodes(context, declared):
    """Check the arguments (raising LaunchError before anything runs); return the nodes."""
    launch_support.check_arguments('closed_loop.launch.py', context.launch_configurations,
                                   declared)
    identifier, managed, respawn = (   # the flags first: they read no file
        launch_support.check_flag(name, LaunchConfiguration(name).perform(context))
        for name in ('identifier', 'managed', 'respawn'))
    checked = launch_support.check_closed_loop(
        LaunchConfiguration('config').perform(context),
        LaunchConfiguration('record').perform(context),
        LaunchConfiguration('output').perform(context),
        LaunchConfiguration('model').perform(context))
    names = ['compensator', launch_support.BENCH]
    if managed:     # launch's lifecycle pieces are imported only when asked for
        from launch_ros.actions import LifecycleNode
    compensator = (LifecycleNode(package='preisach_ff', executable='managed_compensator',
                                 name='compensator', namespace='', output='screen',
                                 parameters=[checked.config], respawn=respawn,
                                 respawn_delay=RESPAWN_DELAY_S)
                   if managed else
                   Node(package='preisach_ff', executable='compensator', name='compensator',
                        output='screen', parameters=[checked.config], respawn=respawn,
                        respawn_delay=RESPAWN_DELAY_S))
    nodes = [compensator,
             # no name=: it would rename every node of the bench's process
             Node(package='preisach_ff', executable=launch_support.BENCH, output='screen',
                  parameters=launch_support.bench_parameters(checked),
                  arguments=([] if checked.record else ['--no-recorder'])
                  + (['--identifier'] if identifier else []))]
    handlers = [RegisterEventHandler(OnProcessExit(
        target_action=node, on_exit=launch_support.exit_handler(name, _shutdown)))
        for name, node in zip(names, nodes) if not (respawn and node is compensator)]
    if respawn:
        handlers.append(RegisterEventHandler(OnProcessExit(
            target_action=compensator, on_exit=_respawned)))
    if managed:
        handlers += _lifecycle(compensator)
    handlers.append(RegisterEventHandler(OnShutdown(on_shutdown=checked.scratch.remove)))
    return handlers + nodes


def _respawned(event, context):
    """Log a compensator's exit before the shutdown: launch starts it again."""
    from launch.actions import LogInfo
    if context.is_shutdown:
        return []
    return [LogInfo(msg=f'compensator exited with status {event.returncode} before the run '
                    f'was complete: respawning it in {RESPAWN_DELAY_S:g} s (its state_file '
                    'restores its memory)')]


def _lifecycle(node):
    """Configure ``node`` whenever its process starts; activate it once it is inactive."""
    from launch.event_handlers import OnProcessStart
    from launch.events import matches_action
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState
    from lifecycle_msgs.msg import Transition

    def change(transition):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition))
    return [RegisterEventHandler(OnProcessStart(
                target_action=node, on_start=[change(Transition.TRANSITION_CONFIGURE)])),
            RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
                entities=[change(Transition.TRANSITION_ACTIVATE)]))]


def generate_launch_description():
    """Return the launch description of the closed loop."""
    arguments = [
        DeclareLaunchArgument('config', default_value='',
                              description='ROS 2 parameters file of the three nodes '
                              '(default: the installed config/demo.yaml)'),
        DeclareLaunchArgument('model', default_value='',
                              description='parameters file of the compensator\'s model (e.g. '
                              'identified.yaml): density, mesh, mode, reversible, input_range, '
                              'output_range, also per channel; the rest from config'),
        DeclareLaunchArgument('record', default_value='true',
                              description='start the MCAP recorder (true or false)'),
        DeclareLaunchArgument('output', default_value='.',
                              description='recorder output: a directory (created; the file '
                              'is run-<UTC time>.mcap) or a path ending .mcap'),
        DeclareLaunchArgument('identifier', default_value='false',
                              description='run the online identifier in the test bench '
                              '(true or false; its section online_identifier: of config)'),
        DeclareLaunchArgument('managed', default_value='false',
                              description='the compensator as a lifecycle node, configured '
                              'and activated by the launch (true or false)'),
        DeclareLaunchArgument('respawn', default_value='false',
                              description='restart a compensator that exits before the run '
                              'is complete, its memory from its state_file (true or false)'),
    ]
    # the declared arguments are the known ones: any other name:= fails the launch
    return LaunchDescription(arguments + [
        OpaqueFunction(function=_nodes, args=[[a.name for a in arguments]])])
