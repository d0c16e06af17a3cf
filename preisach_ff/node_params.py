"""
Shared ROS 2 node plumbing: parameters from :data:`config.SCHEMAS`, health, QoS.

Every node declares the parameters of its schema with a full
``ParameterDescriptor`` (description, read-only flag, numeric range, allowed
choices), reads them back and validates them with :func:`config.validate`, so a
parameters file is checked exactly as ``preisach-ff simulate`` checks it.  A bad
value (also one that rclpy itself rejects, e.g. ``gain: 1`` for a double) ends
the node at start-up with one error line naming the key and exit status
:data:`EXIT_BAD_PARAMETER`.

:class:`Health` keeps the per-message counters (handled, rejected by reason,
gaps, saturation, compute time) and publishes them as a
``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` at 1 Hz.
"""

import array
import collections
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
import rclpy.logging
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import config

__all__ = ['EXIT_BAD_PARAMETER', 'descriptor', 'declare', 'read', 'load', 'merge',
           'init', 'create_node', 'qos', 'take_waiting', 'stamp_ns', 'to_stamp', 'Health']

#: Exit status of a node whose parameters are invalid.
EXIT_BAD_PARAMETER = 2

_KIND_NAMES = {'double': 'a double', 'integer': 'an integer', 'string': 'a string',
               'bool': 'true or false', 'double_array': 'a list of doubles',
               'string_array': 'a list of strings'}


def descriptor(param):
    """Return the ``ParameterDescriptor`` of one schema :class:`config.Param`."""
    desc = ParameterDescriptor(description=param.description, read_only=param.read_only)
    constraints = [_KIND_NAMES[param.kind]]
    if param.length is not None:
        constraints.append(f'exactly {param.length} values')
    if param.choices is not None:
        constraints.append('one of: ' + ', '.join(param.choices))
    if param.low is not None or param.high is not None:
        low = -math.inf if param.low is None else param.low
        high = math.inf if param.high is None else param.high
        each = 'each ' if param.kind.endswith('_array') else ''
        constraints.append(f'{each}in [{low:g}, {high:g}]')
        if param.kind == 'double':
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(max(low, -1.7e308)), to_value=float(min(high, 1.7e308)),
                step=0.0)]
        elif param.kind == 'integer':
            desc.integer_range = [IntegerRange(
                from_value=int(max(low, -2 ** 63)), to_value=int(min(high, 2 ** 63 - 1)),
                step=0)]
    desc.additional_constraints = '; '.join(constraints)
    return desc


def python_value(value):
    """Return a parameter value as plain Python (arrays as lists)."""
    if isinstance(value, (array.array, tuple, np.ndarray)):
        return list(value.tolist() if hasattr(value, 'tolist') else value)
    return value


def _override_error(schema_name, param, value, reason):
    """Turn a value that rclpy refused into the :class:`config.ConfigError` the schema gives."""
    value = python_value(value)
    try:
        param.check(schema_name, value)
    except config.ConfigError as err:
        return err
    return config.ConfigError(schema_name, param.name, f'{reason} (got {value!r})')


def declare(node, schema_name):
    """
    Declare every parameter of ``config.SCHEMAS[schema_name]`` on ``node``.

    Values come from the node's overrides (parameters file, ``-p``) or the
    schema defaults.  An override rclpy refuses (wrong type, out of range) raises
    :class:`config.ConfigError` naming the key.
    """
    overrides = getattr(node, '_parameter_overrides', {})
    for param in config.SCHEMAS[schema_name]:
        try:
            node.declare_parameter(param.name, param.default, descriptor(param))
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            given = overrides.get(param.name)
            raise _override_error(schema_name, param, None if given is None else given.value,
                                  str(err)) from None
    known = {p.name for schema in config.SCHEMAS.values() for p in schema}
    for name in sorted(overrides):
        if name not in known and not node.has_parameter(name) \
                and not name.startswith('qos_overrides.'):
            raise config.ConfigError(schema_name, name, 'unknown parameter; known ones are '
                                     + ', '.join(p.name for p in config.SCHEMAS[schema_name]))


def read(node, schema_name):
    """Return ``{name: value}`` of the node's schema parameters as plain Python values."""
    return {p.name: python_value(node.get_parameter(p.name).value)
            for p in config.SCHEMAS[schema_name]}


def load(node, schema_name):
    """Declare, read and validate a node's parameters; raise :class:`config.ConfigError`."""
    declare(node, schema_name)
    return config.validate(schema_name, read(node, schema_name))


def merge(schema_name, values, parameters, keys=None):
    """
    Return ``values`` updated with the rclpy ``parameters`` being set, each schema-checked.

    Only names of the schema (and in ``keys``, if given) are merged; others are
    left to their owners (e.g. ``use_sim_time``).  Raises
    :class:`config.ConfigError` for a value outside the schema.
    """
    schema = {p.name: p for p in config.SCHEMAS[schema_name]}
    out = dict(values)
    for parameter in parameters:
        if parameter.name in schema and (keys is None or parameter.name in keys):
            out[parameter.name] = schema[parameter.name].check(
                schema_name, python_value(parameter.value))
    return out


def refuse(reason):
    """Return an unsuccessful ``SetParametersResult`` with ``reason``."""
    return SetParametersResult(successful=False, reason=str(reason))


def accept():
    """Return a successful ``SetParametersResult``."""
    return SetParametersResult(successful=True)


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
    except config.ConfigError as err:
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
                   config.SCHEMAS[node_class.NODE_NAME])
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


def stamp_ns(stamp):
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def to_stamp(msg_stamp, nanoseconds):
    """Fill ``builtin_interfaces/Time`` ``msg_stamp`` from integer nanoseconds; return it."""
    msg_stamp.sec, msg_stamp.nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return msg_stamp


class Health:
    """
    Message counters of a node, published on ``/diagnostics`` at 1 Hz.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the counters (publisher and timer are created on it).
    reasons : sequence of str
        Reasons a message can be rejected for; each is reported, also at zero.
    channels : sequence of str
        Channel names for the per-channel saturation counters.
    period : float
        Publication period (s).

    Notes
    -----
    The status reports ``handled``, ``rejected`` and ``rejected.<reason>``,
    ``gaps``, ``resets``, ``saturated.<channel>`` (messages with the command at
    a limit), ``compute_ms_mean``/``_max`` (since start) and
    ``compute_ms_p50``/``_p99`` (since start, from a histogram with
    :data:`BINS_PER_DECADE` logarithmic bins, i.e. within 3 %),
    ``handle_ms_mean``/``_max`` (whole callback), ``subscribers.<topic>`` (matched
    subscriptions of each publisher in :attr:`publishers`), plus any ``extra``
    values.
    The level is WARN while messages were rejected, a gap occurred or a channel
    saturated since the previous report, else OK.

    """

    #: Logarithmic histogram bins per decade of compute time (from 100 ns).
    BINS_PER_DECADE = 40
    _BIN_LOW_S = 1e-7
    _BINS = 9 * BINS_PER_DECADE

    def __init__(self, node, reasons, channels=(), period=1.0):
        self.node = node
        self.handled, self.gaps, self.resets = 0, 0, 0
        self.rejected = {reason: 0 for reason in reasons}
        self.saturated = {name: 0 for name in channels}
        self.extra = {}
        self.publishers = []
        self._histogram = np.zeros(self._BINS + 1, dtype=np.int64)
        self._count = 0
        self._compute_sum = self._compute_max = 0.0
        self._handle_sum = self._handle_max = 0.0
        self._last = self._snapshot()
        self._loggers = {}
        self._logger_name = node.get_logger().name
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', qos('reliable', 10))
        self._timer = node.create_timer(period, self.publish)

    def _snapshot(self):
        return (sum(self.rejected.values()), self.gaps, sum(self.saturated.values()))

    def reject(self, reason, detail=''):
        """Count a dropped message and log it, throttled per reason to one line a second."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        logger = self._loggers.get(reason)
        if logger is None:
            logger = self._loggers[reason] = rclpy.logging.get_logger(self._logger_name)
        logger.warning(f'dropped message ({reason}): {detail} [{self.rejected[reason]} so far]',
                       throttle_duration_sec=1.0)

    def record(self, compute_s, handle_s):
        """Record a handled message's compute and whole-callback times (s)."""
        self.handled += 1
        k = int(math.log10(max(compute_s, self._BIN_LOW_S) / self._BIN_LOW_S)
                * self.BINS_PER_DECADE)
        self._histogram[min(k, self._BINS)] += 1
        self._count += 1
        self._compute_sum += compute_s
        self._compute_max = max(self._compute_max, compute_s)
        self._handle_sum += handle_s
        self._handle_max = max(self._handle_max, handle_s)

    def percentile(self, q):
        """Return a compute-time percentile ``q`` (%, in s): the centre of its histogram bin."""
        if not self._count:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self._histogram), q / 100.0 * self._count))
        return min(self._BIN_LOW_S * 10.0 ** ((k + 0.5) / self.BINS_PER_DECADE),
                   self._compute_max)

    def values(self):
        """Return the reported values as an ordered dict of name -> number."""
        n = max(self._count, 1)
        p50, p99 = self.percentile(50.0), self.percentile(99.0)
        out = collections.OrderedDict(
            handled=self.handled, rejected=sum(self.rejected.values()))
        out.update((f'rejected.{k}', v) for k, v in self.rejected.items())
        out['gaps'], out['resets'] = self.gaps, self.resets
        out.update((f'saturated.{k}', v) for k, v in self.saturated.items())
        out.update(compute_ms_mean=1e3 * self._compute_sum / n,
                   compute_ms_max=1e3 * self._compute_max,
                   compute_ms_p50=1e3 * float(p50), compute_ms_p99=1e3 * float(p99),
                   handle_ms_mean=1e3 * self._handle_sum / n,
                   handle_ms_max=1e3 * self._handle_max)
        out.update((f'subscribers.{pub.topic_name}', pub.get_subscription_count())
                   for pub in self.publishers)
        out.update(self.extra)
        return out

    def publish(self):
        """Publish one ``DiagnosticArray`` with this node's status."""
        now = self._snapshot()
        warn = any(a > b for a, b in zip(now, self._last))
        self._last = now
        values = self.values()
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK,
            name=f'{self.node.get_name()}: messages',
            hardware_id=self.node.get_fully_qualified_name(),
            message=(f'{values["handled"]} handled, {values["rejected"]} rejected, '
                     f'{values["gaps"]} gaps'),
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)


def _fmt(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def wall_seconds():
    """Return a monotonic time in seconds for measuring compute times."""
    return time.perf_counter()
