"""
Builders: the core objects that validated node parameters describe.

:mod:`.schema` checks values; this module turns them into a density, a
:class:`~preisach_ff.core.preisach.PreisachModel`, a compensator bank, plants
(each channel from its :func:`.schema.channel_values`) and a reference signal.
Whatever only the built object can tell (a density file's weights, the explicit
method's stability ``K h A+ < 2``) is reported as a :class:`~.schema.ConfigError`
naming the parameter.
"""

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core import density, signals
from ..core.compensator import Compensator, CompensatorBank, InvalidSetting
from ..core.plant import Plant, PlantBank
from ..core.preisach import PreisachModel, check_reversible
from . import schema
from .schema import ConfigError

__all__ = ['build_weights', 'build_reversible', 'build_model', 'build_bank', 'build_plants',
           'model_values', 'swapped_models', 'Drift', 'plant_drift',
           'build_signal', 'reference', 'SIGNAL_ARGUMENTS', 'sample_count']


def build_weights(values: Mapping[str, Any], node: str = 'compensator') -> NDArray[np.floating]:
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
    # A file on another mesh is resampled, each region keeping its weight.
    return density.resample(weights, n) if weights.shape[0] != n else weights


def build_reversible(values: Mapping[str, Any], node: str = 'compensator'
                     ) -> NDArray[np.floating] | None:
    """Return the checked reversible part of a node's parameters, None for none."""
    try:
        return check_reversible(values['reversible'])
    except ValueError as err:
        raise ConfigError(node, 'reversible', str(err)) from None


def build_model(values: Mapping[str, Any], weights: ArrayLike | None = None,
                node: str = 'compensator') -> PreisachModel:
    """Build the :class:`PreisachModel` of a node's parameters (``weights`` if built)."""
    for key in ('input_range', 'output_range'):   # named as the files name them
        schema.check_ordered(node, values, key)
    return PreisachModel(build_weights(values, node) if weights is None else weights,
                         mode=values['mode'], u_range=values['input_range'],
                         y_range=values['output_range'], initial=values['initial_state'],
                         reversible=build_reversible(values, node))


def model_values(values: Mapping[str, Any], name: str) -> dict[str, Any]:
    """Return the model keys (:data:`schema.LIVE_MODEL_KEYS`) of channel ``name``."""
    own = schema.channel_values(values, name)
    keys = [k for k in schema.LIVE_MODEL_KEYS
            if own['density'] == 'gaussian' or k not in ('density_mean', 'density_cov')]
    return {k: own[k] for k in keys}


def swapped_models(running: Mapping[str, Any], proposed: Mapping[str, Any],
                   node: str = 'compensator', cache: dict[str, Any] | None = None
                   ) -> dict[str, PreisachModel]:
    """
    Return fresh models for the channels whose model keys differ between two configurations.

    ``cache`` (a dict kept by the caller) holds the weights built so far, by
    their parameters, so that checking one key after another and applying the
    result builds each density once.  A density that does not load, a
    decreasing reversible part, bad ranges raise :class:`ConfigError` naming the key.
    """
    out = {}
    for name in proposed['channels']:
        new = model_values(proposed, name)
        if new == model_values(running, name):
            continue
        own = schema.channel_values(proposed, name)
        key = repr(tuple(own[k] for k in ('mesh', 'density', 'density_mean', 'density_cov')))
        weights = None if cache is None else cache.get(key)
        try:
            if weights is None:
                weights = build_weights(own, node)
            out[name] = build_model(own, weights, node)
        except ConfigError as err:
            prefix = '' if own[err.key] == proposed.get(err.key) else f'{name}.'
            raise ConfigError(node, prefix + err.key, str(err).split(': ', 1)[1]) from None
        if cache is not None:
            # the weights as loaded, not the model's: a model built from them again
            # normalizes them as a fresh start does, so its digest is the one a restart
            # with these parameters computes (normalizing twice may change the last bit)
            cache[key] = weights
    return out


def _channels(values, node):
    """
    Yield ``(name, effective values, model)`` per channel (:func:`schema.channel_values`).

    Channels with the same density parameters share one built density (and so one
    set of Everett tables, see :mod:`preisach_ff.core.preisach`).
    """
    built = {}
    for name in values['channels']:
        own = schema.channel_values(values, name)
        key = tuple(repr(own[k]) for k in ('mesh', 'density', 'density_mean', 'density_cov'))
        if key not in built:
            try:
                built[key] = build_weights(own, node)
            except ConfigError as err:
                prefix = '' if own['density'] == values['density'] else f'{name}.'
                raise ConfigError(node, prefix + 'density', str(err).split(': ', 1)[1]) \
                    from None
        try:
            model = build_model(own, built[key], node)
        except ConfigError as err:
            prefix = '' if own[err.key] == values[err.key] else f'{name}.'
            raise ConfigError(node, prefix + err.key, str(err).split(': ', 1)[1]) from None
        built[key] = model.weights      # the shared, validated weights: no copy, no digest
        yield name, own, model


def build_bank(values: Mapping[str, Any]) -> CompensatorBank:
    """Build the compensator bank (one model per channel, own settings) from its parameters."""
    channels = {}
    for name, own, model in _channels(values, 'compensator'):
        try:
            channels[name] = Compensator(model, own['gain'], method=own['method'],
                                         max_step=own['max_step'],
                                         limits=own['command_limits'],
                                         initial_command=own['initial_command'])
        except InvalidSetting as err:
            key = err.setting if own[err.setting] == values[err.setting] \
                else f'{name}.{err.setting}'
            raise ConfigError('compensator', key, f'{err} (channel {name})') from None
    return CompensatorBank(channels)


def build_plants(values: Mapping[str, Any]) -> PlantBank:
    """Build the :class:`PlantBank`, one simulated :class:`Plant` per channel."""
    return PlantBank({
        name: Plant(model, lag_time_constant=own['lag_time_constant'],
                    noise_std=own['noise_std'], seed=values['seed'] + index)
        for index, (name, own, model) in enumerate(_channels(values, 'plant_simulator'))})


@dataclass
class Drift:
    """A plant's scheduled change: at ``at`` s of reference time, the channels take ``models``."""

    at: float
    models: dict


def plant_drift(values: Mapping[str, Any]) -> Drift | None:
    """
    Return the drift of the plant simulator's parameters, None without one.

    Every channel with a ``density_after`` gets a model with that density and
    ``reversible_after`` (its mesh, mode and ranges as before); the swap
    (:meth:`~preisach_ff.core.bank.Bank.swap`) carries the memory over, so the
    output steps to the after-change model's value.
    """
    after = {}
    for name in values['channels']:
        own = schema.channel_values(values, name)
        if not own['density_after']:
            continue
        changed = dict(own, density=own['density_after'], reversible=own['reversible_after'])
        try:
            after[name] = build_model(changed, None, 'plant_simulator')
        except ConfigError as err:
            key = {'density': 'density_after', 'reversible': 'reversible_after'}.get(
                err.key, err.key)
            raise ConfigError('plant_simulator', key, str(err).split(': ', 1)[1]) from None
    return Drift(values['change_at'], after) if after else None


def sample_count(values: Mapping[str, Any]) -> int:
    """Return the samples ``N = round(duration * rate) + 1`` the reference generator publishes."""
    return int(round(values['duration'] * values['rate'])) + 1


#: The constructor arguments of each signal kind (:data:`~preisach_ff.core.signals.KINDS`)
#: and the reference generator parameters that give them.
SIGNAL_ARGUMENTS = {
    'chirp': {k: k for k in ('amplitude', 'f0', 'f1', 'duration', 'offset')},
    'zigzag': {k: k for k in ('duration', 'periods', 'amplitude_start', 'amplitude_end')},
    'sine': {k: k for k in ('amplitude', 'frequency', 'offset')},
    'constant': {'value': 'value'},
    'csv': {'path': 'csv_path', 'channels': 'channels'},
    'forc': {'levels': 'forc_levels', 'amplitude': 'amplitude', 'offset': 'offset',
             'ramp_rate': 'ramp_rate', 'duration': 'duration'},
    'excitation': {'extrema': 'excitation_extrema', 'amplitude': 'amplitude',
                   'offset': 'offset', 'seed': 'seed', 'ramp_rate': 'ramp_rate',
                   'duration': 'duration'},
}


def build_signal(values: Mapping[str, Any],
                 channels: Sequence[str] | None = None) -> signals.Signal:
    """
    Build the reference signal that the reference generator's parameters describe.

    :func:`preisach_ff.core.signals.make` with the arguments of
    :data:`SIGNAL_ARGUMENTS`; a forc or excitation signal must fit in ``duration``
    (a :class:`~.schema.ConfigError` if not, as for an unreadable CSV).  A CSV
    with a column per channel is checked against ``channels`` (default the
    generator's own ``channels``; offline the compensator's): see
    :class:`~preisach_ff.core.signals.CsvPlayback`; :func:`reference` samples it.
    """
    kind = values['signal']
    if channels is not None:
        values = dict(values, channels=list(channels))
    arguments = {arg: values[key] for arg, key in SIGNAL_ARGUMENTS[kind].items()}
    try:
        signal = signals.make(kind, **arguments)
    except ValueError as err:
        raise ConfigError('reference_generator', 'csv_path' if kind == 'csv' else 'signal',
                          str(err)) from None
    if isinstance(signal, signals.Ramps) and signal.duration > values['duration'] * (1 + 1e-9):
        raise ConfigError('reference_generator', 'duration', f'the {kind} '
                          f'signal at ramp_rate {values["ramp_rate"]:g} takes '
                          f'{signal.duration:g} s; set duration >= that or ramp_rate 0')
    return signal


def reference(signal: signals.Signal, t: NDArray[np.floating],
              channels: int) -> NDArray[np.floating]:
    """
    Return ``r`` of every channel at the times ``t``, shape ``(len(t), channels)``.

    One value a sample (most signals, a CSV of one column) drives every channel;
    a CSV of a column per channel (:func:`build_signal`) gives each its own.
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(signal(t), dtype=float).reshape(len(t), -1)
    return np.broadcast_to(r, (len(t), channels))
