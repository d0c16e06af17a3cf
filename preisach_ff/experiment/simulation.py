"""
Offline closed loop reference -> compensator -> command -> plant (Fig. 1, section V).

The same parameters file that configures the ROS nodes describes the run: the
reference generator's signal sampled at its rate, the compensator bank and one
simulated plant per channel driven by the command samples.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from ..core import metrics
from . import build, schema
from .contract import INFO_KEYS

__all__ = ['Run', 'run_info', 'apply_overrides', 'simulate']

_CHUNK = 1000     # samples per compiled call (one progress-bar step)


def run_info(params):
    """Return the experiment keys of metrics.json from validated node parameters."""
    comp, ref = params['compensator'], params['reference_generator']
    info = {key: comp[key] for key in INFO_KEYS[:-1]}
    info['reference_rate_hz'] = ref['rate']
    info['amplitude'] = ref['amplitude'] if ref['signal'] in ('chirp', 'sine') else None
    return info


@dataclass
class Run:
    """
    Recorded signals of one run, one column per channel.

    ``t`` are the reference sample times from 0; ``r``, ``u``, ``y_model``
    (``y*``) and ``y`` have shape ``(samples, channels)``; ``frequency`` is the
    chirp's instantaneous frequency per sample or ``None``; ``info`` holds the
    experiment keys (:data:`INFO_KEYS`, ``None`` where unknown) and the reference
    ``amplitude``.
    """

    channels: list
    t: np.ndarray
    r: np.ndarray
    u: np.ndarray
    y_model: np.ndarray
    y: np.ndarray
    frequency: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    wall_time_s: float = 0.0

    def metrics(self, name=None):
        """Return the metrics dict of ``simulate``'s metrics.json for one channel."""
        k = 0 if name is None else self.channels.index(name)
        out = {key: self.info.get(key) for key in INFO_KEYS}
        out['channel'] = self.channels[k]
        out.update(metrics.compute(self.t, self.r[:, k], self.y_model[:, k], self.y[:, k],
                                   frequency=self.frequency))
        out['wall_time_s'] = self.wall_time_s
        return out


def apply_overrides(params, mode=None, method=None, gain=None, mesh=None, max_step=None):
    """
    Return a copy of validated node parameters with command-line overrides.

    ``mode`` and ``mesh`` change the compensator's model and the plant alike (the
    paper's plant is an identical model); ``method``, ``gain`` and ``max_step``
    change the compensator.  An override applies to every channel (per-channel
    entries of that key are dropped).  The result is validated again.
    """
    out = {node: dict(values) for node, values in params.items()}
    both = {k: v for k, v in (('mode', mode), ('mesh', mesh)) if v is not None}
    comp = {k: v for k, v in (('method', method), ('gain', gain), ('max_step', max_step))
            if v is not None}
    for node, changes in (('compensator', {**both, **comp}), ('plant_simulator', both)):
        values = {k: v for k, v in out[node].items() if k.rpartition('.')[2] not in changes}
        out[node] = schema.validate(node, {**values, **changes})
    return out


def simulate(params, progress=None):
    """
    Run the closed loop offline.

    Parameters
    ----------
    params : dict
        Validated parameters ``{node: values}``, as from :func:`.params_file.load_file`.
    progress : callable, optional
        ``progress(iterable, total)`` wrapper for a progress bar (e.g. tqdm).

    Returns
    -------
    Run

    """
    comp, plant_cfg, ref = (params[n] for n in schema.NODES)
    if plant_cfg['channels'] != comp['channels']:
        raise schema.ConfigError('plant_simulator', 'channels',
                                 f'must equal the compensator channels {comp["channels"]}')
    bank = build.build_bank(comp)
    plants = build.build_plants(plant_cfg)
    signal = build.build_signal(ref)
    count = build.sample_count(ref)
    t = np.arange(count) / ref['rate']
    r_one = np.asarray(signal(t), dtype=float)
    names = bank.names
    r = np.repeat(r_one[:, None], len(names), axis=1)
    u, y_model, y = (np.empty_like(r) for _ in range(3))
    chunks = range(0, count, _CHUNK)
    if progress is not None:
        chunks = progress(chunks, len(chunks))
    start = time.perf_counter()
    for k in chunks:
        u[k:k + _CHUNK], y_model[k:k + _CHUNK], y[k:k + _CHUNK] = bank.run_loop(
            plants, t[k:k + _CHUNK], r[k:k + _CHUNK])
    wall = time.perf_counter() - start
    freq = signal.frequency(t) if hasattr(signal, 'frequency') else None
    return Run(names, t, r, u, y_model, y, freq, run_info(params), wall)
