"""
The parameter schema of the nodes, shared by the ROS nodes and the offline simulator.

Every parameter is declared once in :data:`SCHEMAS` (kind, default, range or choices,
description); the nodes declare theirs from it (:mod:`preisach_ff.ros.params`) and
``preisach-ff simulate`` validates a parameters file's values with :func:`validate`
(read by :mod:`.params_file`), so both check every value the same way.  Validation
builds nothing and imports no compiled code: the checks that need the model (a
density file's weights, the explicit method's stability) are made once, when
:mod:`.build` builds it.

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

from ..core import density, signals
from ..core.options import INITIAL_STATES, METHODS, MODES
from .contract import DIAGNOSTICS, MODEL_TOPIC, TOPICS

__all__ = ['Param', 'ConfigError', 'SCHEMAS', 'NODES', 'OPTIONAL_NODES', 'LIVE_MODEL_KEYS',
           'CHANNEL_KEYS', 'validate', 'check_ordered', 'defaults',
           'param', 'channel_values']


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
              '(n (n + 1) / 2 hysterons)', 1, 1000, read_only=False),
        Param('mode', 'string', 'continuous', f'{prefix_help} evaluation: discrete relays '
              '(staircase) or continuous (C0, cell-uniform density)', choices=MODES,
              read_only=False),
        Param('density', 'string', 'uniform', f'{prefix_help} Preisach density: uniform, '
              'gaussian, or a path to an n x n .npy/.csv weight array', read_only=False),
        Param('density_mean', 'double_array', [0.2, -0.2], 'gaussian density mean '
              '(alpha, beta), normalized', -10.0, 10.0, length=2, read_only=False),
        Param('density_cov', 'double_array', [0.15, 0.05, 0.05, 0.15], 'gaussian density '
              'covariance [s_aa, s_ab, s_ba, s_bb], symmetric positive definite', -100.0, 100.0,
              length=4, read_only=False),
        Param('reversible', 'double_array', [0.0], f'{prefix_help} reversible part R(u) '
              'beside the hysteresis, y = H[u] + R(u): its increments over m equal pieces of '
              'input_range as shares of the output range (each >= 0, R non-decreasing; sum '
              '< 1, the hysteresis carries the rest); [0.0]: none, [0.9]: a linear term '
              'carrying 90 %', -1e9, 1e9, read_only=False),
        Param('input_range', 'double_array', [-1.0, 1.0], f'{prefix_help} input domain '
              '[u_min, u_max] mapped onto [-1, 1]', -1e9, 1e9, length=2, read_only=False),
        Param('output_range', 'double_array', [-1.0, 1.0], f'{prefix_help} output range '
              '[y_min, y_max] at saturation', -1e9, 1e9, length=2, read_only=False),
        Param('initial_state', 'string', 'negative', f'{prefix_help} initial memory',
              choices=INITIAL_STATES, read_only=True),
    )


#: The names of the model parameters of a compensator or plant (in the schema's order).
_MODEL_PARAMETERS = tuple(p.name for p in _model_params(''))


def _state_params(node):
    return (
        Param('state_file', 'string', '', f'file that keeps the {node} memory of every channel '
              'across restarts (written atomically every state_period s and at shutdown, '
              'loaded at start if it fits the model); empty for none', read_only=True),
        Param('state_period', 'double', 1.0, 'seconds between two writes of state_file; 0 '
              'writes it at shutdown only', 0.0, 3600.0, read_only=True),
    )


#: A ROS topic name (absolute, relative or private ``~/``), without substitutions.
_TOPIC_NAME = re.compile(r'^(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')

_CHANNELS = Param('channels', 'string_array', ['actuator'], 'channel names, in the order of '
                  'the command array', read_only=True)
#: ``channels`` of the nodes whose model swaps live: settable, but only to its value (a
#: ``ros2 param load`` of an identified.yaml sets it too).
_LIVE_CHANNELS = replace(_CHANNELS, read_only=False, description=_CHANNELS.description
                         + ' (fixed while the node runs: only its present value is accepted)')

#: The model parameters that swap a running compensator's or plant's model (see
#: ``docs/keeping_current.md``): all but the read-only ``initial_state``, which only
#: matters at start (the :data:`~preisach_ff.core.options.MODEL_KEYS` and a built-in
#: density's ``density_mean``, ``density_cov``).
LIVE_MODEL_KEYS = tuple(p.name for p in _model_params('') if not p.read_only)

SCHEMAS = {
    'compensator': (_LIVE_CHANNELS,) + _model_params('model') + (
        Param('swap_time', 'double', 1.0, 'after a live model swap the loop moves from the '
              'old model\'s output to the new one\'s over this many seconds, so the command '
              'does not jump (0: at once)', 0.0, 3600.0),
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
              '(s); 0 learns it from the stream; a stamp step of k periods (k >= 2, within 5 %, '
              'on a grid, at most reference_timeout) counts k - 1 references as lost',
              0.0, 3600.0,
              read_only=True),
        Param('state_decimation', 'integer', 1, 'publish ~/state with every this many-th '
              'sample of the reference stamp grid only, from the first (10 at 1000 '
              'channels: the state is 3 values per channel; commands are never decimated)',
              1, 1000000, read_only=True),
    ) + _state_params('compensator'),
    'plant_simulator': (_LIVE_CHANNELS,) + _model_params('plant') + (
        Param('density_after', 'string', '', 'drift: the plant density after change_at '
              '(uniform, gaussian or an n x n .npy/.csv file, on the plant mesh); empty: no '
              'drift', read_only=True),
        Param('reversible_after', 'double_array', [0.0], 'drift: the plant reversible part '
              'after change_at (as reversible)', -1e9, 1e9, read_only=True),
        Param('change_at', 'double', 0.0, 'drift: seconds of reference time (from the first '
              'command stamp) at which the plant takes density_after and reversible_after',
              0.0, 1e9, read_only=True),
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
        Param('csv_path', 'string', '', 'CSV of "t, r" rows for signal csv (one column for '
              'every channel), or with a header row "t,<channel>,..." a column per channel',
              read_only=True),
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
        Param('wait_for', 'string_array', [''], "topics of the loop, e.g. ['/commands', "
              "'/output'], that must each have a publisher and a subscriber matched to each "
              "other (as their nodes report in /diagnostics) before the first sample; [''] "
              'waits for none of them', read_only=True),
        Param('wait_timeout', 'double', 30.0, 'seconds (after start_delay) to wait for the '
              'wait_for topics; then the run does not start and the node exits with status 3',
              0.1, 86400.0, read_only=True),
    ),
    'online_identifier': (
        Param('apply', 'bool', True, 'swap a better candidate into the running compensator; '
              'false only writes the candidate files and reports', read_only=True),
        Param('period', 'double', 5.0, 'seconds of samples between two refits of a channel',
              0.1, 86400.0, read_only=True),
        Param('window', 'double', 20.0, 'seconds of the newest commands and outputs over which '
              'a candidate is judged against the running model (in a channel in which no '
              'change was seen: forgetting_time, if longer)', 1.0, 86400.0, read_only=True),
        Param('margin', 'double', 0.25, 'a candidate is swapped in when its worst error '
              'max abs(y - prediction) over the window is below (1 - margin) times the '
              'running model\'s and the estimate beat it by as much out of sample over the '
              'window, or tied it on every block (and it is not rougher)',
              0.0, 0.99,
              read_only=True),
        Param('refine_interval', 'double', 600.0, 'least seconds between two swaps of a '
              'channel in which no change of the actuator was seen (refinements); for five '
              'forgetting times after a change the swaps follow as the evidence allows', 0.0,
              1e7, read_only=True),
        Param('forgetting_time', 'double', 60.0, 'seconds in which the weight of a sample in '
              'the recursive estimate falls to 1/e', 1.0, 1e7, read_only=True),
        Param('out_dir', 'string', 'identifier', 'directory of the candidate files '
              '(candidate-<n>.npy/.yaml, refits/<channel>.jsonl, report.json); relative to '
              'the working directory', read_only=True),
        Param('compensator', 'string', '/compensator', 'node whose model is refitted and '
              'swapped', read_only=True),
        Param('channels', 'string_array', [''], 'channels followed ([] or [\'\']: all of '
              'the compensator\'s; a ROS parameters file cannot hold an empty list, rclpy '
              'refuses it: write [\'\'] or leave the key out)', read_only=True),
        Param('cpu_budget', 'double', 0.2, 'share of one core the identifier (its '
              'callbacks and refits) may take on average (the worker processes: '
              'ceil(cpu_budget))', 0.01, 64.0, read_only=True),
        Param('estimate_mesh', 'integer', 0, 'mesh of the estimates (0: the running '
              'model\'s, at most 40, smaller when the normal equations of all channels would '
              'pass 256 MB); a refit of one channel takes 0.7 s of a core at 40, 5 s at 60',
              0, 100, read_only=True),
        Param('sample_rate', 'double', 0.0, 'samples per second kept of each channel (0: all, '
              'at most 20000 per second over all channels together)', 0.0, 1e6,
              read_only=True),
        Param('warn_error', 'double', 0.1, '/diagnostics goes WARN when a channel\'s running '
              'model misses the output by more than this share of its output range', 0.0,
              10.0, read_only=True),
        Param('niceness', 'integer', 19, 'nice value (at least) of the refit worker processes: '
              'refits take the CPU the loop leaves; 0 runs them as the loop', 0, 19,
              read_only=True),
    ),
}
SCHEMAS['recorder'] = (
    Param('topics', 'string_array', [t.recorded.lstrip('/') for t in TOPICS.values()]
          + [MODEL_TOPIC.recorded.lstrip('/'), DIAGNOSTICS.lstrip('/')], 'topics to record '
          "(relative names resolve in the node's namespace); each is subscribed once a "
          'publisher appears', read_only=True),
    Param('output', 'string', '.', 'MCAP file, or directory for a new run-<UTC time>.mcap',
          read_only=True),
    Param('chunk_size', 'integer', 1024 * 1024, 'uncompressed MCAP chunk size in bytes (a '
          'chunk is also written every second; lost on SIGKILL at most)', 1024, 2 ** 31 - 1,
          read_only=True),
    Param('experiment', 'string', '', 'parameters file of the recorded run, stored as the '
          "MCAP metadata record 'preisach_ff' (for preisach-ff analyze); empty for none",
          read_only=True),
    Param('experiment_files', 'string_array', [''], "the user's files experiment was made "
          'from, named in the metadata instead of its path: [config, model] (a launch with '
          'model:= writes experiment as a scratch file of both, removed at its end); '
          "[''] for experiment's own path", read_only=True),
    Param('compression', 'string', 'zstd', 'chunk compression',
          choices=('zstd', 'lz4', 'none'), read_only=True),
    Param('queue_depth', 'integer', 1000, 'keep-last history depth of every subscription '
          '(messages)', 1, 100000, read_only=True),
    Param('names', 'string', 'every', "the name[] of the run's JointState topics "
          '(/reference, /compensator/state, /output): in every message as received, or in '
          "each topic's first only (the others recorded with an empty name[], read back "
          'with the first\'s names; many channels: their arrays without per-sample names)',
          choices=('every', 'first'), read_only=True),
    Param('stamp_timeout', 'double', 0.1, 'a longer stamp step of a run topic is a pause, '
          'not a loss (s)', 1e-6, 3600.0, read_only=True),
)
#: The nodes of an experiment's parameters file (``simulate`` runs them offline).
NODES = ('compensator', 'plant_simulator', 'reference_generator')
#: Nodes that run only when a parameters file has their section.
OPTIONAL_NODES = ('online_identifier',)

#: Keys a channel may set for itself as ``<channel>.<key>`` (overriding ``<key>``): every
#: model parameter, and the loop's own.
CHANNEL_KEYS = {
    'compensator': _MODEL_PARAMETERS + ('gain', 'method', 'max_step', 'command_limits',
                                        'initial_command'),
    'plant_simulator': _MODEL_PARAMETERS + ('noise_std', 'lag_time_constant',
                                            'density_after', 'reversible_after'),
    'reference_generator': (),
    'online_identifier': (),
    'recorder': (),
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
    channels = out.get('channels', [])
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


def check_ordered(node: str, values: Mapping[str, Any], key: str, prefix: str = '') -> None:
    """Raise :class:`ConfigError` naming ``prefix + key`` unless ``values[key]`` has min < max."""
    if not values[key][0] < values[key][1]:
        raise ConfigError(node, prefix + key, f'needs min < max (got {list(values[key])})')


def _check_rules(node, out, prefix):
    """Cross-parameter rules of one (channel's) set of values; ``prefix`` names the keys."""
    for key in ('input_range', 'output_range', 'command_limits'):
        if key in out:
            check_ordered(node, out, key, prefix)
    if node in ('compensator', 'plant_simulator') and out['density'] == 'gaussian':
        cov = out['density_cov']
        try:
            density.check_gaussian(out['density_mean'], [cov[:2], cov[2:]])
        except ValueError as err:
            raise ConfigError(node, prefix + 'density_cov', str(err)) from None
    elif node == 'reference_generator' and out['signal'] == 'csv' and not os.path.isfile(
            out['csv_path']):
        raise ConfigError(node, 'csv_path', f'no such file {out["csv_path"]!r}')
    if node == 'reference_generator':
        bad = [t for t in out['wait_for'] if t and not _TOPIC_NAME.match(t)]
        if bad:
            raise ConfigError(node, 'wait_for', f'not a topic name: {bad[0]!r} (names such '
                              f"as '/commands': letters, digits, _ between /) (got "
                              f'{out["wait_for"]})')
