"""
The Jazzy ``main()`` pattern of every node, its ``--help``, QoS and timing helpers.

A bad parameter ends a node at start-up with one error line naming the key and
exit status :data:`EXIT_BAD_PARAMETER`.
"""

import sys
import time

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
import rclpy.logging
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..experiment import schema

__all__ = ['EXIT_BAD_PARAMETER', 'init', 'create_node', 'help_requested', 'print_help',
           'run_node', 'qos', 'take_waiting', 'wall_seconds', 'BATCH']

#: Exit status of a node whose parameters are invalid.
EXIT_BAD_PARAMETER = 2


def init(args, name):
    """
    Initialize rclpy with ``args``; on an unreadable parameters file log, return False.

    rcl parses ``--params-file`` files here, so a YAML syntax error surfaces
    as ``RCLError`` before any node exists; it gets one error line on logger
    ``name`` instead of a traceback.
    """
    try:
        rclpy.init(args=args)
    except RuntimeError as err:  # rclpy._rclpy_pybind11.RCLError
        rclpy.logging.get_logger(name).error(f'bad parameters: {err}')
        return False
    return True


def create_node(node_class, *args, **kwargs):
    """
    Construct ``node_class``; on a bad parameter log one error line and return None.

    Call after ``rclpy.init``.  The line reads ``bad parameter <node>.<key>: why
    (got value)`` on the node's logger; the caller exits with
    :data:`EXIT_BAD_PARAMETER`.
    """
    name = getattr(node_class, 'NODE_NAME', node_class.__name__)
    try:
        return node_class(*args, **kwargs)
    except schema.ConfigError as err:
        rclpy.logging.get_logger(name).error(f'bad parameter {err}')
    except ParameterException as err:
        rclpy.logging.get_logger(name).error(f'bad parameter: {err}')
    return None


def help_requested(args=None):
    """Return whether ``-h``/``--help`` is among the non-ROS arguments (default argv)."""
    argv = sys.argv[1:] if args is None else list(args)[1:]
    ours = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    return '-h' in ours or '--help' in ours


def print_help(name, doc, params=()):
    """Print a node's usage, its module docstring and its parameter schema."""
    print(f'usage: ros2 run preisach_ff {name} [--ros-args --params-file FILE] '
          '[--ros-args -p NAME:=VALUE ...]\n')
    print(doc.strip())
    if params:
        print('\nparameters:')
    for p in params:
        bounds = '' if p.low is None else f', [{p.low:g}, {p.high:g}]'
        choices = '' if p.choices is None else f', one of {"|".join(p.choices)}'
        ro = ', read-only' if p.read_only else ''
        print(f'  {p.name} ({p.kind}, default {p.default!r}{bounds}{choices}{ro})\n'
              f'      {p.description}')


def run_node(node_class, args=None, until_done=False):
    """
    Run a node in the Jazzy ``main()`` pattern; return the process exit status.

    ``rclpy.init``; construct (a bad parameter gives :data:`EXIT_BAD_PARAMETER`);
    spin until Ctrl-C or external shutdown -- or, with ``until_done``, until the
    node's ``finished`` future completes (status 0, else 1); destroy; try_shutdown.
    ``-h``/``--help`` prints the node's docstring and parameters instead.
    """
    if help_requested(args):
        print_help(node_class.NODE_NAME, sys.modules[node_class.__module__].__doc__,
                   schema.SCHEMAS[node_class.NODE_NAME])
        return 0
    if not init(args, getattr(node_class, 'NODE_NAME', node_class.__name__)):
        return EXIT_BAD_PARAMETER
    node = create_node(node_class)
    if node is None:
        rclpy.try_shutdown()
        return EXIT_BAD_PARAMETER
    try:
        if until_done:
            rclpy.spin_until_future_complete(node, node.finished)
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0 if not until_done or node.finished.done() else 1


def qos(reliability='reliable', depth=10):
    """Return a keep-last ``QoSProfile`` (``reliable`` or ``best_effort``, ``depth``)."""
    policy = (ReliabilityPolicy.BEST_EFFORT if reliability == 'best_effort'
              else ReliabilityPolicy.RELIABLE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=policy)


#: Messages a subscription callback takes at most beyond the one it was called with.
BATCH = 100


def take_waiting(subscription, handler, limit=BATCH):
    """
    Pass up to ``limit`` messages already waiting on ``subscription`` to ``handler``.

    Called at the end of a subscription callback: under a backlog the
    messages are handled in order without a round through the executor, which
    costs more per message than the handling itself.
    """
    with subscription.handle:
        take = subscription.handle.take_message
        for _ in range(limit):
            taken = take(subscription.msg_type, subscription.raw)
            if taken is None:
                return
            handler(taken[0])


def wall_seconds():
    """Return a monotonic time in seconds for measuring compute times."""
    return time.perf_counter()
