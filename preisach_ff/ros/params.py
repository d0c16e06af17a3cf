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
gives them.
"""

import array
import math

import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from ..experiment import schema

__all__ = ['NODE_OPTIONS', 'descriptor', 'python_value', 'given', 'declare', 'read', 'load',
           'merge', 'refuse', 'accept']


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
    to_declare = list(schema.SCHEMAS[schema_name])
    plain = {p.name for p in to_declare}
    to_declare += [schema.param(schema_name, name) for name in sorted(overrides)  # <ch>.<key>
                   if name not in plain and schema.param(schema_name, name) is not None]
    for param in to_declare:
        try:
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
    """Return ``{name: value}`` of the node's schema parameters as plain Python values."""
    out = {p.name: python_value(node.get_parameter(p.name).value)
           for p in schema.SCHEMAS[schema_name]}
    for channel in out.get('channels', ()):
        for key, parameter in node.get_parameters_by_prefix(channel).items():
            if key in schema.CHANNEL_KEYS[schema_name]:
                out[f'{channel}.{key}'] = python_value(parameter.value)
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
    return out


def refuse(reason):
    """Return an unsuccessful ``SetParametersResult`` with ``reason``."""
    return SetParametersResult(successful=False, reason=str(reason))


def accept():
    """Return a successful ``SetParametersResult``."""
    return SetParametersResult(successful=True)
