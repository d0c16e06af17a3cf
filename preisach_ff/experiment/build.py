"""
Builders: the core objects that validated node parameters describe.

:mod:`.schema` checks values; this module turns them into a density, a
:class:`~preisach_ff.core.preisach.PreisachModel`, a compensator bank, plants
and a reference signal.  Whatever only the built object can tell (a density
file's weights, the explicit method's stability ``K h A+ < 2``) is reported as a
:class:`~.schema.ConfigError` naming the parameter.
"""

from ..core import density, signals
from ..core.compensator import Compensator, CompensatorBank, InvalidSetting
from ..core.plant import Plant
from ..core.preisach import PreisachModel
from .schema import ConfigError

__all__ = ['build_weights', 'build_model', 'build_bank', 'build_plants', 'build_signal']


def build_weights(values, node='compensator'):
    """Build the validated hysteron weights of a node's parameters (ConfigError if bad)."""
    try:
        return _weights(values)
    except ValueError as err:
        raise ConfigError(node, 'density', str(err)) from None


def _weights(values):
    n, name = values['mesh'], values['density']
    if name == 'uniform':
        return density.uniform(n)
    if name == 'gaussian':
        return density.gaussian(n, values['density_mean'],
                                [values['density_cov'][:2], values['density_cov'][2:]])
    weights = density.load(name)
    if weights.shape[0] != n:
        raise ValueError(f'density file {name} is {weights.shape[0]} x '
                         f'{weights.shape[0]}, but mesh is {n}')
    return weights


def build_model(values, weights=None, node='compensator'):
    """Build the :class:`PreisachModel` of a node's parameters (``weights`` if built)."""
    return PreisachModel(build_weights(values, node) if weights is None else weights,
                         mode=values['mode'], u_range=values['input_range'],
                         y_range=values['output_range'], initial=values['initial_state'])


def build_bank(values):
    """Build the compensator bank (one model per channel) from its parameters."""
    weights = build_weights(values)
    try:
        return CompensatorBank({
            name: Compensator(build_model(values, weights), values['gain'],
                              method=values['method'], max_step=values['max_step'],
                              limits=values['command_limits'],
                              initial_command=values['initial_command'])
            for name in values['channels']})
    except InvalidSetting as err:
        raise ConfigError('compensator', err.setting, str(err)) from None


def build_plants(values):
    """Build one simulated :class:`Plant` per channel from its parameters."""
    weights = build_weights(values, 'plant_simulator')
    return {name: Plant(build_model(values, weights, 'plant_simulator'),
                        lag_time_constant=values['lag_time_constant'],
                        noise_std=values['noise_std'], seed=values['seed'] + index)
            for index, name in enumerate(values['channels'])}


def build_signal(values):
    """Build the reference signal that the reference generator's parameters describe."""
    kind = values['signal']
    if kind == 'chirp':
        return signals.Chirp(values['amplitude'], values['f0'], values['f1'],
                             values['duration'], values['offset'])
    if kind == 'zigzag':
        return signals.Zigzag(values['duration'], values['periods'],
                              values['amplitude_start'], values['amplitude_end'])
    if kind == 'sine':
        return signals.Sine(values['amplitude'], values['frequency'], values['offset'])
    if kind == 'constant':
        return signals.Constant(values['value'])
    try:
        return signals.CsvPlayback(values['csv_path'])
    except ValueError as err:
        raise ConfigError('reference_generator', 'csv_path', str(err)) from None
