"""
Parameters of the three nodes, shared by the ROS nodes and the offline simulator.

One ROS 2 parameters file (a section per node, ``/**`` for shared entries, each
with ``ros__parameters``) describes an experiment; ``preisach-ff simulate`` reads
it with :func:`load_file` and the nodes declare the same parameters from
:data:`SCHEMAS`, so both validate every value the same way.  Validation builds
nothing: the checks that need the model (a density file's weights, the explicit
method's stability) are made once, when :mod:`.build` builds it.
"""

import math
import os
from dataclasses import dataclass

import yaml

from ..core import density, signals
from ..core.compensator import METHODS
from ..core.preisach import INITIAL_STATES, MODES

__all__ = ['Param', 'ConfigError', 'SCHEMAS', 'NODES', 'load_file', 'validate',
           'defaults', 'packaged_config']


class ConfigError(ValueError):
    """A bad parameter: names the node, the key and what is allowed."""

    def __init__(self, node, key, message):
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
    low: float = None
    high: float = None
    choices: tuple = None
    length: int = None
    read_only: bool = False

    def check(self, node, value):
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
        Param('input_range', 'double_array', [-1.0, 1.0], f'{prefix_help} input domain '
              '[u_min, u_max] mapped onto [-1, 1]', -1e9, 1e9, length=2, read_only=True),
        Param('output_range', 'double_array', [-1.0, 1.0], f'{prefix_help} output range '
              '[y_min, y_max] at saturation', -1e9, 1e9, length=2, read_only=True),
        Param('initial_state', 'string', 'negative', f'{prefix_help} initial memory',
              choices=INITIAL_STATES, read_only=True),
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
        Param('reference_depth', 'integer', 10, 'QoS keep-last depth of the reference '
              'subscription', 1, 100000, read_only=True),
    ),
    'plant_simulator': (_CHANNELS,) + _model_params('plant') + (
        Param('noise_std', 'double', 0.0, 'standard deviation of additive output noise',
              0.0, 1e9, read_only=True),
        Param('seed', 'integer', 0, 'noise random seed', 0, 2 ** 31 - 1, read_only=True),
        Param('lag_time_constant', 'double', 0.0, 'first-order input lag time constant (s); '
              '0 for none', 0.0, 3600.0, read_only=True),
    ),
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
        Param('start_delay', 'double', 1.0, 'seconds to wait after start-up before the first '
              'sample (lets subscribers connect)', 0.0, 3600.0, read_only=True),
        Param('min_subscribers', 'integer', 1, 'matched reference subscribers to wait for '
              'before the first sample', 1, 1000, read_only=True),
    ),
}
NODES = tuple(SCHEMAS)


def defaults(node):
    """Return the default values of a node's parameters."""
    return {p.name: p.default for p in SCHEMAS[node]}


def validate(node, values):
    """
    Check a node's parameter values and return them complete with defaults.

    Unknown keys and bad values raise :class:`ConfigError`; cross-parameter rules
    (unique channels, ordered ranges, a positive definite covariance, an
    existing CSV file) are checked too.
    """
    schema = {p.name: p for p in SCHEMAS[node]}
    unknown = sorted(set(values) - set(schema))
    if unknown:
        raise ConfigError(node, unknown[0], f'unknown parameter; known ones are '
                          f'{", ".join(sorted(schema))}')
    out = defaults(node)
    out.update({k: schema[k].check(node, v) for k, v in values.items()})
    if len(set(out['channels'])) != len(out['channels']):
        raise ConfigError(node, 'channels', f'names must be unique (got {out["channels"]})')
    for key in ('input_range', 'output_range', 'command_limits'):
        if key in out and not out[key][0] < out[key][1]:
            raise ConfigError(node, key, f'needs min < max (got {out[key]})')
    if node in ('compensator', 'plant_simulator') and out['density'] == 'gaussian':
        cov = out['density_cov']
        try:
            density.check_gaussian(out['density_mean'], [cov[:2], cov[2:]])
        except ValueError as err:
            raise ConfigError(node, 'density_cov', str(err)) from None
    elif node == 'reference_generator' and out['signal'] == 'csv' and not os.path.isfile(
            out['csv_path']):
        raise ConfigError(node, 'csv_path', f'no such file {out["csv_path"]!r}')
    return out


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
    of other nodes (e.g. ``recorder``) are returned as they are, unvalidated.
    Relative density and CSV paths are taken relative to ``base_dir`` (default
    the file's directory) when they exist there.
    """
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError('file', os.fspath(path), f'cannot read parameters: {err}') from None
    if not isinstance(doc, dict):
        raise ConfigError('file', os.fspath(path), 'expected a mapping of node sections')
    sections = {}
    for name, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ConfigError(str(name), 'ros__parameters', 'each section needs a '
                              'ros__parameters mapping')
        sections[str(name).strip('/').split('/')[-1] or '**'] = body['ros__parameters']
    shared = sections.pop('**', {})
    known = {p.name for schema in SCHEMAS.values() for p in schema}
    stray = sorted(set(shared) - known)
    if stray:
        raise ConfigError('/**', stray[0], 'is not a parameter of any node')
    base_dir = os.path.dirname(os.path.abspath(path)) if base_dir is None else base_dir
    result = {}
    for node in NODES:
        names = {p.name for p in SCHEMAS[node]}
        values = {k: v for k, v in shared.items() if k in names}
        values.update(sections.pop(node, {}))
        for key in ('density', 'csv_path'):
            candidate = os.path.join(base_dir, str(values.get(key, '')))
            if values.get(key) and not os.path.isabs(values[key]) and os.path.exists(candidate):
                values[key] = candidate
        result[node] = validate(node, values)
    result.update(sections)
    return result
