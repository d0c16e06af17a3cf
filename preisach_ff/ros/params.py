"""
Parameters of the nodes from :data:`preisach_ff.experiment.schema.SCHEMAS`.

Every node declares the parameters of its schema with a full
``ParameterDescriptor`` (description, read-only flag, numeric range, allowed
choices), reads them back and validates them with :func:`schema.validate`, so a
parameters file is checked exactly as ``preisach-ff simulate`` checks it.  A bad
value (also one that rclpy itself rejects, e.g. ``gain: 1`` for a double)
raises :class:`~preisach_ff.experiment.schema.ConfigError` naming the key.
Per-channel parameters ``<channel>.<key>`` (:data:`schema.CHANNEL_KEYS`) are
declared, with the descriptor of ``key``, when the parameters file or ``-p``
gives them; one for a channel that ``channels`` does not name (``q.gain``) is
refused as ``simulate`` refuses it, at start-up and in a live set.

The same file means the same thing for ``ros2 run``, the launch files and
``simulate``: a relative ``density`` or ``csv_path`` is taken relative to the
parameters file that gives it, when it exists there (as
:func:`preisach_ff.experiment.params_file.load_config` does).  rclpy 7.1.6 parses the
``--params-file`` arguments in rcl and keeps no Python view of them, so
:func:`params_files` reads them from the arguments the process handed to
``rclpy.init`` (:func:`preisach_ff.ros.runtime.init` keeps them; ``sys.argv``
otherwise), in the ``--ros-args`` sections as rcl reads them.

Live sets as ``ros2 param set`` types them: it reads ``20000`` as an integer; a
pre-set callback (:func:`accept_integers`) turns an integer (or a list of
integers) given to a double (array) parameter into the double before rclpy's
type and range checks, so ``ros2 param set /compensator gain 20000`` is
``gain = 20000.0``, checked as any other value.  Parameters files stay strict
(``gain: 1`` is refused, as ``simulate`` refuses it).
"""

import array
import math
import os
import sys
import weakref

import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from ..experiment import params_file, schema
from . import runtime

__all__ = ['NODE_OPTIONS', 'descriptor', 'python_value', 'given', 'declare', 'read', 'load',
           'merge', 'refuse', 'accept', 'params_files', 'resolve_paths', 'accept_integers',
           'add_pre_set', 'FILE_KEYS']

#: Parameters whose value is a file path, taken relative to the parameters file.
FILE_KEYS = params_file.FILE_KEYS


_KIND_NAMES = {'double': 'a double', 'integer': 'an integer', 'string': 'a string',
               'bool': 'true or false', 'double_array': 'a list of doubles',
               'string_array': 'a list of strings'}


def descriptor(param):
    """Return the ``ParameterDescriptor`` of one schema :class:`schema.Param`."""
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
    """Turn a value that rclpy refused into the :class:`schema.ConfigError` the schema gives."""
    value = python_value(value)
    try:
        param.check(schema_name, value)
    except schema.ConfigError as err:
        return err
    return schema.ConfigError(schema_name, param.name, f'{reason} (got {value!r})')


#: Keyword arguments of ``rclpy.node.Node`` for the nodes that :func:`declare` parameters.
NODE_OPTIONS = {'automatically_declare_parameters_from_overrides': True}

#: Parameters that rclpy's ``Node`` declares itself.
_ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def given(node):
    """
    Return ``{name: rclpy Parameter}`` given to ``node`` (file, ``-p``), undeclared again.

    Public rclpy API: the node is made with :data:`NODE_OPTIONS`, so rclpy has
    declared every override as it came (without type or range); this reads them
    and undeclares them, so that :func:`declare` declares each with its
    descriptor (and rclpy applies the override and its checks).
    """
    out = {}
    for name, parameter in node.get_parameters_by_prefix('').items():
        if name in _ROS_PARAMETERS or name.startswith('qos_overrides.'):
            continue
        out[name] = parameter
        node.undeclare_parameter(name)
    return out


def declare(node, schema_name):
    """
    Declare every parameter of ``schema.SCHEMAS[schema_name]`` on ``node``.

    ``node`` must be made with :data:`NODE_OPTIONS`.  Values come from the
    node's overrides (parameters file, ``-p``, read by :func:`given`) or the
    schema defaults.  An override rclpy refuses (wrong type, out of range) raises
    :class:`schema.ConfigError` naming the key.
    """
    overrides = given(node)
    resolved = resolve_paths(node.get_name(), {
        name: p.value for name, p in overrides.items()
        if name.rpartition('.')[2] in FILE_KEYS and isinstance(p.value, str)})
    to_declare = list(schema.SCHEMAS[schema_name])
    plain = {p.name for p in to_declare}
    to_declare += [schema.param(schema_name, name) for name in sorted(overrides)  # <ch>.<key>
                   if name not in plain and schema.param(schema_name, name) is not None]
    add_pre_set(node, accept_integers(schema_name))
    for param in to_declare:
        try:
            if param.name in resolved:
                node.declare_parameter(param.name, resolved[param.name], descriptor(param),
                                       ignore_override=True)
            else:
                node.declare_parameter(param.name, param.default, descriptor(param))
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            value = overrides[param.name].value if param.name in overrides else None
            raise _override_error(schema_name, param, value, str(err)) from None
    known = {p.name for declared in schema.SCHEMAS.values() for p in declared}
    for name in sorted(overrides):
        if name not in known and not node.has_parameter(name) \
                and not any(schema.param(other, name) for other in schema.NODES) \
                and not name.startswith('qos_overrides.'):
            raise schema.ConfigError(schema_name, name, 'unknown parameter; known ones are '
                                     + ', '.join(p.name for p in schema.SCHEMAS[schema_name]))


def read(node, schema_name):
    """
    Return ``{name: value}`` of the node's schema parameters as plain Python values.

    Every declared ``<channel>.<key>`` is included, also one of a channel that
    ``channels`` does not name, so that :func:`schema.validate` refuses it.
    """
    out = {p.name: python_value(node.get_parameter(p.name).value)
           for p in schema.SCHEMAS[schema_name]}
    for name, parameter in node.get_parameters_by_prefix('').items():
        if name not in out and '.' in name and schema.param(schema_name, name) is not None:
            out[name] = python_value(parameter.value)
    return out


def load(node, schema_name):
    """Declare, read and validate a node's parameters; raise :class:`schema.ConfigError`."""
    declare(node, schema_name)
    return schema.validate(schema_name, read(node, schema_name))


def merge(schema_name, values, parameters, keys=None):
    """
    Return ``values`` updated with the rclpy ``parameters`` being set, each schema-checked.

    Only names of the schema, also ``<channel>.<key>`` (and with the key in
    ``keys``, if given), are merged; others are left to their owners (e.g.
    ``use_sim_time``).  Raises :class:`schema.ConfigError` for a value outside
    the schema.
    """
    out = dict(values)
    for parameter in parameters:
        param = schema.param(schema_name, parameter.name)
        if param is not None and (keys is None or parameter.name.rpartition('.')[2] in keys):
            out[parameter.name] = param.check(schema_name, python_value(parameter.value))
            channel = parameter.name.rpartition('.')[0]
            channels = out.get('channels', ())
            if channel and channel not in channels:
                raise schema.ConfigError(schema_name, parameter.name, f'no channel {channel!r} '
                                         f'(channels are {channels})')
    return out


def refuse(reason):
    """Return an unsuccessful ``SetParametersResult`` with ``reason``."""
    return SetParametersResult(successful=False, reason=str(reason))


def accept():
    """Return a successful ``SetParametersResult``."""
    return SetParametersResult(successful=True)


def params_files(args=None):
    """
    Return the ``--params-file`` paths of the process's ROS arguments, in order.

    ``args`` default: those handed to :func:`preisach_ff.ros.runtime.init`, else
    ``sys.argv``.  As rcl reads them: only inside ``--ros-args`` sections (each
    ends at ``--`` or the end).
    """
    args = list(runtime.init_args() or sys.argv) if args is None else list(args)
    found, ros, k = [], False, 0
    while k < len(args):
        arg = args[k]
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and k + 1 < len(args):
            found.append(args[k + 1])
            k += 1
        k += 1
    return found


def resolve_paths(node_name, values, files=None):
    """
    Return ``values`` (``{name: path}``) with relative paths made absolute as ``simulate`` does.

    A relative path is taken relative to the directory of the last parameters
    file (``files``, default :func:`params_files`) whose section of
    ``node_name`` (or ``/**``) gives it, when it exists there; any other (given
    by ``-p``, or missing there) stays as it is (relative to the working
    directory, where rcl's own reader would look).
    """
    out = dict(values)
    pending = {k: v for k, v in values.items() if v and not os.path.isabs(v)}
    for path in reversed(params_files() if files is None else files):
        if not pending:
            break
        try:
            sections = params_file.read_sections(path, resolve=False)
        except schema.ConfigError:
            continue
        given_here = dict(sections.get('**', {}), **sections.get(node_name, {}))
        base = os.path.dirname(os.path.abspath(path))
        for name in [n for n, v in pending.items() if given_here.get(n) == v]:
            if os.path.exists(os.path.join(base, pending[name])):
                out[name] = os.path.abspath(os.path.join(base, pending[name]))
            del pending[name]
    return out


#: The pre-set hooks of each node, applied in order by its one rclpy pre-set callback.
_PRE_SET = weakref.WeakKeyDictionary()


def add_pre_set(node, hook):
    """
    Add ``hook`` (parameters in, parameters out) to ``node``'s pre-set chain.

    rclpy 7.1 hands every pre-set callback the request as it came and
    concatenates what they return, so two callbacks would set each parameter
    twice (the second time unconverted); the node registers one callback that
    passes the request through its hooks in the order they were added.
    """
    hooks = _PRE_SET.get(node)
    if hooks is None:
        hooks = _PRE_SET[node] = []

        def chain(parameters):
            for each in hooks:
                parameters = each(parameters)
            return parameters
        node.add_pre_set_parameters_callback(chain)
    hooks.append(hook)


def accept_integers(schema_name):
    """
    Return a pre-set parameters callback that takes integers for the schema's doubles.

    ``ros2 param set /compensator gain 20000`` sends an integer (the command
    line is read as YAML); the callback hands rclpy ``gain = 20000.0`` (and
    ``[-1, 1]`` as ``[-1.0, 1.0]`` for a double array), so its type and range
    checks and the node's own apply to the double.
    """
    def callback(parameters):
        out = []
        for parameter in parameters:
            param = schema.param(schema_name, parameter.name)
            value = parameter.value
            if param is not None and param.kind == 'double' \
                    and parameter.type_ == Parameter.Type.INTEGER:
                parameter = Parameter(parameter.name, Parameter.Type.DOUBLE, float(value))
            elif param is not None and param.kind == 'double_array' \
                    and parameter.type_ == Parameter.Type.INTEGER_ARRAY:
                parameter = Parameter(parameter.name, Parameter.Type.DOUBLE_ARRAY,
                                      [float(v) for v in value])
            out.append(parameter)
        return out
    return callback
