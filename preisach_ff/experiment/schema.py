"""
Parameters of the three nodes, shared by the ROS nodes and the offline simulator.

One ROS 2 parameters file (a section per node, ``/**`` for shared entries, each
with ``ros__parameters``) describes an experiment; ``preisach-ff simulate`` reads
it with :func:`load_file` and the nodes declare the same parameters from
:data:`SCHEMAS`, so both validate every value the same way.  Validation builds
nothing: the checks that need the model (a density file's weights, the explicit
method's stability) are made once, when :mod:`.build` builds it.

Per channel, the compensator and the plant simulator take ``<channel>.<key>``
entries (a nested mapping per channel in the file) that override ``<key>`` for
that channel only, for the keys of :data:`CHANNEL_KEYS`; :func:`channel_values`
returns a channel's effective values (see ``config/README.md``).
"""

import math
import os
import re
from dataclasses import dataclass, replace
from typing import Any, Mapping

import yaml

from ..core import density, signals
from ..core.compensator import METHODS
from ..core.preisach import INITIAL_STATES, MODES

__all__ = ['Param', 'ConfigError', 'SCHEMAS', 'NODES', 'CHANNEL_KEYS', 'ROS_BOOLEANS',
           'load_file', 'load_text', 'merge_files', 'dump_file', 'validate', 'defaults',
           'packaged_config', 'param', 'channel_values']

#: Plain scalars that ROS 2's parameters-file parser (rcl_yaml_param_parser) reads as
#: booleans; PyYAML reads ``y``/``n`` as strings, so both loaders are taught the same.
ROS_BOOLEANS = {v: True for v in (
    'y', 'Y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON')}
ROS_BOOLEANS.update((v, False) for v in ('n', 'N', 'no', 'No', 'NO', 'false', 'False',
                                         'FALSE', 'off', 'Off', 'OFF'))


class _RosLoader(yaml.SafeLoader):
    """A YAML loader that types plain scalars as ROS 2 does (``y`` is a boolean)."""

    def construct_yaml_bool(self, node):
        """Return the boolean of a plain scalar in :data:`ROS_BOOLEANS`."""
        return ROS_BOOLEANS[self.construct_scalar(node)]

    def construct_mapping(self, node, deep=False):
        """Return a mapping whose keys are names, as ROS 2 reads them (``y:`` is ``'y'``)."""
        self.flatten_mapping(node)
        return {key.value if isinstance(key, yaml.ScalarNode)
                else self.construct_object(key, deep=deep):
                self.construct_object(value, deep=deep) for key, value in node.value}


_RosLoader.add_constructor('tag:yaml.org,2002:bool', _RosLoader.construct_yaml_bool)
_RosLoader.add_implicit_resolver(
    'tag:yaml.org,2002:bool', re.compile('^(?:' + '|'.join(ROS_BOOLEANS) + ')$'),
    list('yYnNtTfFoO'))


class _RosDumper(yaml.SafeDumper):
    """A YAML dumper that quotes every string ROS 2 would read as a boolean."""

    def represent_str(self, data):
        """Represent ``data``, single-quoted when it is one of :data:`ROS_BOOLEANS`."""
        style = "'" if data in ROS_BOOLEANS else None
        return self.represent_scalar('tag:yaml.org,2002:str', data, style=style)


_RosDumper.add_representer(str, _RosDumper.represent_str)


def dump_file(doc, stream):
    """Write ``doc`` (``{node: {'ros__parameters': {...}}}``) as ROS 2 reads it back."""
    yaml.dump(doc, stream, Dumper=_RosDumper, sort_keys=False, default_flow_style=None)


class ConfigError(ValueError):
    """A bad parameter: names the node, the key and what is allowed."""

    def __init__(self, node: str, key: str, message: str) -> None:
        super().__init__(f'{node}.{key}: {message}')
        self.node, self.key = node, key


@dataclass(frozen=True)
class Param:
    """
    One declared parameter.

    ``kind`` is one of ``double``, ``integer``, ``string``, ``bool``,
    ``double_array`` and ``string_array``; ``low``/``high`` bound numbers (and
    every element of a double array), ``choices`` bound strings, ``length`` fixes
    an array's length; ``read_only`` parameters cannot change once a node runs.
    """

    name: str
    kind: str
    default: object
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None
    read_only: bool = False

    def check(self, node: str, value: Any) -> Any:
        """Return ``value`` if it fits this parameter, else raise :class:`ConfigError`."""
        def fail(why):
            raise ConfigError(node, self.name, f'{why} (got {value!r})')
        if self.kind in ('double_array', 'string_array'):
            if not isinstance(value, (list, tuple)):
                fail(f'expected a list of {self.kind[:-6]}s')
            items = list(value)
            if self.length is not None and len(items) != self.length:
                fail(f'expected {self.length} values')
            if not items:
                fail('expected a non-empty list')
            for item in items:
                self._check_scalar(self.kind[:-6], item, fail)
            return [float(v) for v in items] if self.kind == 'double_array' else items
        self._check_scalar(self.kind, value, fail)
        return float(value) if self.kind == 'double' else value

    def _check_scalar(self, kind, value, fail):
        if kind == 'double':
            if isinstance(value, bool) or not isinstance(value, float):
                fail('expected a double (write e.g. 1.0, not 1)')
            if not math.isfinite(value):
                fail('expected a finite number')
        elif kind == 'integer':
            if isinstance(value, bool) or not isinstance(value, int):
                fail('expected an integer')
        elif kind == 'string':
            if not isinstance(value, str):
                fail('expected a string')
            if self.choices is not None and value not in self.choices:
                fail(f'allowed values are {", ".join(self.choices)}')
        elif kind == 'bool' and not isinstance(value, bool):
            fail('expected true or false')
        if kind in ('double', 'integer'):
            if self.low is not None and value < self.low:
                fail(f'must be >= {self.low:g}')
            if self.high is not None and value > self.high:
                fail(f'must be <= {self.high:g}')


def _model_params(prefix_help):
    return (
        Param('mesh', 'integer', 400, f'{prefix_help} mesh size n of the (beta, alpha) plane '
              '(n (n + 1) / 2 hysterons)', 1, 1000, read_only=True),
        Param('mode', 'string', 'continuous', f'{prefix_help} evaluation: discrete relays '
              '(staircase) or continuous (C0, cell-uniform density)', choices=MODES,
              read_only=True),
        Param('density', 'string', 'uniform', f'{prefix_help} Preisach density: uniform, '
              'gaussian, or a path to an n x n .npy/.csv weight array', read_only=True),
        Param('density_mean', 'double_array', [0.2, -0.2], 'gaussian density mean '
              '(alpha, beta), normalized', -10.0, 10.0, length=2, read_only=True),
        Param('density_cov', 'double_array', [0.15, 0.05, 0.05, 0.15], 'gaussian density '
              'covariance [s_aa, s_ab, s_ba, s_bb], symmetric positive definite', -100.0, 100.0,
              length=4, read_only=True),
        Param('reversible', 'double_array', [0.0], f'{prefix_help} reversible part R(u) '
              'beside the hysteresis, y = H[u] + R(u): its increments over m equal pieces of '
              'input_range as shares of the output range (each >= 0, R non-decreasing; sum '
              '< 1, the hysteresis carries the rest); [0.0]: none, [0.9]: a linear term '
              'carrying 90 %', -1e9, 1e9, read_only=True),
        Param('input_range', 'double_array', [-1.0, 1.0], f'{prefix_help} input domain '
              '[u_min, u_max] mapped onto [-1, 1]', -1e9, 1e9, length=2, read_only=True),
        Param('output_range', 'double_array', [-1.0, 1.0], f'{prefix_help} output range '
              '[y_min, y_max] at saturation', -1e9, 1e9, length=2, read_only=True),
        Param('initial_state', 'string', 'negative', f'{prefix_help} initial memory',
              choices=INITIAL_STATES, read_only=True),
    )


def _state_params(node):
    return (
        Param('state_file', 'string', '', f'file that keeps the {node} memory of every channel '
              'across restarts (written atomically every state_period s and at shutdown, '
              'loaded at start if it fits the model); empty for none', read_only=True),
        Param('state_period', 'double', 1.0, 'seconds between two writes of state_file; 0 '
              'writes it at shutdown only', 0.0, 3600.0, read_only=True),
    )


_CHANNELS = Param('channels', 'string_array', ['actuator'], 'channel names, in the order of '
                  'the command array', read_only=True)

SCHEMAS = {
    'compensator': (_CHANNELS,) + _model_params('model') + (
        Param('gain', 'double', 6000.0, 'integral gain K of u = K int(r - y*) dt (1/s)',
              1e-6, 1e9),
        Param('method', 'string', 'implicit', 'integration: explicit (forward Euler, '
              'paper), implicit (backward Euler, any K) or inverse (K -> inf baseline)',
              choices=METHODS),
        Param('max_step', 'double', 1e-5, 'largest internal step h of the explicit method '
              '(s); needs K h max_slope < 2', 1e-8, 1.0),
        Param('command_limits', 'double_array', [-1.0, 1.0], 'command limits [u_min, u_max]; '
              'the integrator never winds up beyond them', -1e9, 1e9, length=2),
        Param('initial_command', 'double', 0.0, 'first command u0 (the integrator start)',
              -1e9, 1e9, read_only=True),
        Param('reference_timeout', 'double', 0.1, 'a longer gap between references holds '
              'the command and re-synchronizes (s)', 1e-6, 3600.0),
        Param('reference_reliability', 'string', 'reliable', 'QoS reliability of the '
              'reference subscription', choices=('reliable', 'best_effort'), read_only=True),
        Param('reference_depth', 'integer', 1000, 'QoS keep-last depth of the reference '
              'subscription (1000: 1 s of a 1 kHz stream waits instead of being dropped)',
              1, 100000, read_only=True),
        Param('reference_period', 'double', 0.0, 'expected period of the reference stamps '
              '(s); 0 learns it from the stream; a stamp step over 1.5 periods (and at most '
              'reference_timeout) counts the missing references as lost', 0.0, 3600.0,
              read_only=True),
    ) + _state_params('compensator'),
    'plant_simulator': (_CHANNELS,) + _model_params('plant') + (
        Param('noise_std', 'double', 0.0, 'standard deviation of additive output noise',
              0.0, 1e9, read_only=True),
        Param('seed', 'integer', 0, 'noise random seed', 0, 2 ** 31 - 1, read_only=True),
        Param('lag_time_constant', 'double', 0.0, 'first-order input lag time constant (s); '
              '0 for none', 0.0, 3600.0, read_only=True),
        Param('command_period', 'double', 0.0, 'expected period of the reference stamps the '
              'commands carry (s); 0 learns it; a longer step (up to command_timeout) counts '
              'the missing commands as lost', 0.0, 3600.0, read_only=True),
        Param('command_timeout', 'double', 0.1, 'a longer step between command stamps is a '
              'pause of the stream, not a loss (s)', 1e-6, 3600.0, read_only=True),
        Param('command_reliability', 'string', 'reliable', 'QoS reliability of the '
              'commands subscription', choices=('reliable', 'best_effort'), read_only=True),
        Param('command_depth', 'integer', 1000, 'QoS keep-last depth of the commands '
              'subscription', 1, 100000, read_only=True),
    ) + _state_params('plant_simulator'),
    'reference_generator': (_CHANNELS,) + (
        Param('signal', 'string', 'chirp', 'reference signal', choices=tuple(signals.KINDS),
              read_only=True),
        Param('rate', 'double', 1000.0, 'publication rate (Hz)', 0.1, 100000.0,
              read_only=True),
        Param('duration', 'double', 10.0, 'run length (s); also the chirp sweep time and '
              'zigzag length', 1e-3, 1e6, read_only=True),
        Param('amplitude', 'double', 0.9, 'chirp/sine amplitude', -1e9, 1e9, read_only=True),
        Param('f0', 'double', 0.1, 'chirp start frequency (Hz)', 0.0, 1e6, read_only=True),
        Param('f1', 'double', 10.0, 'chirp end frequency (Hz)', 0.0, 1e6, read_only=True),
        Param('frequency', 'double', 1.0, 'sine frequency (Hz)', 0.0, 1e6, read_only=True),
        Param('offset', 'double', 0.0, 'chirp/sine offset', -1e9, 1e9, read_only=True),
        Param('periods', 'integer', 10, 'zigzag periods over the duration', 1, 1000000,
              read_only=True),
        Param('amplitude_start', 'double', 0.1, 'zigzag start amplitude', -1e9, 1e9,
              read_only=True),
        Param('amplitude_end', 'double', 1.0, 'zigzag end amplitude', -1e9, 1e9,
              read_only=True),
        Param('value', 'double', 0.0, 'constant reference value', -1e9, 1e9, read_only=True),
        Param('csv_path', 'string', '', 'CSV of "t, r" rows for signal csv', read_only=True),
        Param('forc_levels', 'integer', 20, 'forc: number of reversal levels (cells of the '
              'plane excited)', 1, 1000, read_only=True),
        Param('excitation_extrema', 'integer', 40, 'excitation: number of alternating '
              'extrema', 4, 1000000, read_only=True),
        Param('seed', 'integer', 0, 'excitation: random seed of the amplitudes', 0,
              2 ** 31 - 1, read_only=True),
        Param('ramp_rate', 'double', 0.0, 'forc/excitation: ramp speed (input units/s); 0 '
              'fills duration', 0.0, 1e9, read_only=True),
        Param('publish_as', 'string', 'reference', 'publish the signal as the reference '
              '(JointState on reference) or as the actuator command itself '
              '(Float64MultiArray on commands: open-loop drive for identification)',
              choices=('reference', 'command'), read_only=True),
        Param('start_delay', 'double', 1.0, 'seconds to wait after start-up before the first '
              'sample (lets subscribers connect)', 0.0, 3600.0, read_only=True),
        Param('min_subscribers', 'integer', 1, 'matched reference subscribers to wait for '
              'before the first sample', 1, 1000, read_only=True),
    ),
}
NODES = tuple(SCHEMAS)

_MODEL_KEYS = tuple(p.name for p in _model_params(''))
#: Keys a channel may set for itself as ``<channel>.<key>`` (overriding ``<key>``).
CHANNEL_KEYS = {
    'compensator': _MODEL_KEYS + ('gain', 'method', 'max_step', 'command_limits',
                                  'initial_command'),
    'plant_simulator': _MODEL_KEYS + ('noise_std', 'lag_time_constant'),
    'reference_generator': (),
}


def param(node: str, name: str) -> Param | None:
    """
    Return the :class:`Param` of a node's parameter ``name``, or None if unknown.

    A per-channel name ``<channel>.<key>`` (``key`` in :data:`CHANNEL_KEYS`) gets
    the checks of ``key`` under its own name; the channel itself is not checked
    here (see :func:`validate`).
    """
    schema = {p.name: p for p in SCHEMAS[node]}
    if name in schema:
        return schema[name]
    channel, _, key = name.rpartition('.')
    if channel and key in CHANNEL_KEYS[node]:
        return replace(schema[key], name=name)
    return None


def channel_values(values: Mapping[str, Any], name: str) -> dict[str, Any]:
    """
    Return the effective values of channel ``name`` from a node's validated values.

    Every ``<name>.<key>`` entry replaces ``key``; the result has the plain keys of
    the node's schema only (no per-channel entries), as the builders take it.
    """
    prefix = name + '.'
    out = {k: v for k, v in values.items() if '.' not in k}
    out.update({k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)})
    return out


def defaults(node: str) -> dict[str, Any]:
    """Return the default values of a node's parameters."""
    return {p.name: p.default for p in SCHEMAS[node]}


def validate(node: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """
    Check a node's parameter values and return them complete with defaults.

    Unknown keys and bad values raise :class:`ConfigError`; cross-parameter rules
    (unique channels, ordered ranges, a positive definite covariance, an
    existing CSV file) are checked too, for every channel's effective values
    (:func:`channel_values`).  Per-channel entries ``<channel>.<key>`` are kept
    as given, for channels of ``channels`` only.
    """
    checked = {}
    for key, value in values.items():
        spec = param(node, key)
        if spec is None:
            raise ConfigError(node, key, 'unknown parameter; known ones are '
                              f'{", ".join(sorted(p.name for p in SCHEMAS[node]))}, and '
                              f'<channel>.<key> for key in {", ".join(CHANNEL_KEYS[node])}')
        checked[key] = spec.check(node, value)
    out = defaults(node)
    out.update(checked)
    channels = out['channels']
    if len(set(channels)) != len(channels):
        raise ConfigError(node, 'channels', f'names must be unique (got {channels})')
    for key in out:
        if '.' in key and key.rpartition('.')[0] not in channels:
            raise ConfigError(node, key, f'no channel {key.rpartition(".")[0]!r} '
                              f'(channels are {channels})')
    _check_rules(node, out, '')
    for name in channels:
        if any(k.startswith(name + '.') for k in out):
            _check_rules(node, channel_values(out, name), name + '.')
    return out


def _check_rules(node, out, prefix):
    """Cross-parameter rules of one (channel's) set of values; ``prefix`` names the keys."""
    for key in ('input_range', 'output_range', 'command_limits'):
        if key in out and not out[key][0] < out[key][1]:
            raise ConfigError(node, prefix + key, f'needs min < max (got {out[key]})')
    if node in ('compensator', 'plant_simulator') and out['density'] == 'gaussian':
        cov = out['density_cov']
        try:
            density.check_gaussian(out['density_mean'], [cov[:2], cov[2:]])
        except ValueError as err:
            raise ConfigError(node, prefix + 'density_cov', str(err)) from None
    elif node == 'reference_generator' and out['signal'] == 'csv' and not os.path.isfile(
            out['csv_path']):
        raise ConfigError(node, 'csv_path', f'no such file {out["csv_path"]!r}')


def packaged_config(name):
    """Return the path of a parameters file shipped in the package's ``config/``."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    source = os.path.join(root, 'config', name)
    if os.path.exists(source):
        return source
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('preisach_ff'), 'config', name)


def load_file(path, base_dir=None):
    """
    Read a ROS 2 parameters file into ``{node: values}`` for the three nodes.

    Sections are matched by node name (with or without a leading ``/`` or a
    namespace); ``/**`` entries apply to every node that declares them.  Sections
    of other nodes (e.g. ``recorder``) are returned unvalidated.  Nested mappings
    are per-channel sections (``x: {gain: 8000.0}``), flattened into dotted names
    (``x.gain``) as rclpy does.  Relative density (also ``<channel>.density``)
    and CSV paths are taken relative to ``base_dir`` (default the file's
    directory) when they exist there.
    """
    return _validated(_read(path, base_dir))


def load_text(text, base_dir=None):
    """
    Read the text of a ROS 2 parameters file as :func:`load_file` reads a file.

    E.g. the run's parameters file kept in a recording's metadata record;
    relative file paths are taken relative to ``base_dir`` (default: kept).
    """
    try:
        doc = yaml.load(text, Loader=_RosLoader)
    except yaml.YAMLError as err:
        raise ConfigError('file', '<text>', f'cannot read parameters: {err}') from None
    return _validated(_sections(doc, '<text>', base_dir))


def _validated(sections):
    """Return ``{node: values}`` of flattened sections, the three nodes validated."""
    shared = sections.pop('**', {})
    stray = sorted(k for k in shared if not any(param(node, k) for node in NODES))
    if stray:
        raise ConfigError('/**', stray[0], 'is not a parameter of any node')
    result = {}
    for node in NODES:
        values = {k: v for k, v in shared.items() if param(node, k) is not None}
        values.update(sections.pop(node, {}))
        result[node] = validate(node, values)
    result.update(sections)
    return result


def merge_files(paths):
    """
    Return the parameters document of several files applied in order.

    As with several ``--params-file`` arguments, a later file's entry wins over
    an earlier one's, key by key within a section; a node's own section beats
    ``/**`` (see :func:`load_file`).  File paths in it are made absolute, so the
    document (written with :func:`dump_file`) loads from anywhere.
    """
    merged = {}
    for path in paths:
        for name, values in _read(path).items():
            merged.setdefault(name, {}).update(values)
    return {('/**' if name == '**' else name): {'ros__parameters': values}
            for name, values in merged.items()}


def _read(path, base_dir=None):
    """Return ``{section: flattened values}`` of a parameters file, file paths resolved."""
    try:
        with open(path) as f:
            doc = yaml.load(f, Loader=_RosLoader)
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError('file', os.fspath(path), f'cannot read parameters: {err}') from None
    return _sections(doc, os.fspath(path), os.path.dirname(os.path.abspath(path))
                     if base_dir is None else base_dir)


def _sections(doc, source, base_dir):
    """Return ``{section: flattened values}`` of a document, paths resolved in ``base_dir``."""
    if not isinstance(doc, dict):
        raise ConfigError('file', source, 'expected a mapping of node sections')
    sections = {}
    for name, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ConfigError(str(name), 'ros__parameters', 'each section needs a '
                              'ros__parameters mapping')
        values = _flatten(body['ros__parameters'])
        for key, value in values.items():
            if base_dir is not None and key.rpartition('.')[2] in ('density', 'csv_path') \
                    and value and isinstance(value, str) and not os.path.isabs(value) \
                    and os.path.exists(os.path.join(base_dir, value)):
                values[key] = os.path.abspath(os.path.join(base_dir, value))
        sections.setdefault(str(name).strip('/').split('/')[-1] or '**', {}).update(values)
    return sections


def _flatten(mapping, prefix=''):
    """Flatten nested mappings into dotted names, as rclpy does with a parameters file."""
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out
