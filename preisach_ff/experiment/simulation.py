"""
Offline runs: the closed loop (Fig. 1, section V) and the open-loop identification run.

The same parameters file that configures the ROS nodes describes the run: the
reference generator's signal sampled at its rate, the compensator bank and one
simulated plant per channel driven by the command samples (reference ->
compensator -> command -> plant); with ``publish_as: command`` the signal is the
command itself (:func:`open_loop`).
"""

import time
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from . import build, schema
from .run import Run, run_info

__all__ = ['apply_overrides', 'simulate', 'open_loop']

_CHUNK = 1000     # samples per compiled call (one progress-bar step)


def apply_overrides(params: Mapping[str, Mapping[str, Any]], mode: str | None = None,
                    method: str | None = None, gain: float | None = None,
                    mesh: int | None = None, max_step: float | None = None
                    ) -> dict[str, dict[str, Any]]:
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


def simulate(params: Mapping[str, Mapping[str, Any]],
             progress: Callable[..., Iterable[Any]] | None = None) -> Run:
    """
    Run the closed loop offline.

    Parameters
    ----------
    params : dict
        Validated parameters ``{node: values}``, as from :func:`.params_file.load_config`.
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


def open_loop(params: Mapping[str, Mapping[str, Any]],
              progress: Callable[..., Iterable[Any]] | None = None
              ) -> tuple[list[str], NDArray[np.floating], NDArray[np.floating],
                         NDArray[np.floating]]:
    """
    Drive the simulated plants open loop, as ``launch/identify.launch.py`` does.

    The reference generator's signal (``publish_as: command``), sampled at its
    rate, is the command of every channel; each sample is answered by one
    plant output (``PlantBank.step``, as the plant simulator node answers a
    command).  ``progress`` wraps the samples as in :func:`simulate`.  Returns
    ``(channels, t, u, y)``: the plant's channels, the sample times from 0 and
    the commands and outputs, shape ``(samples, channels)``.
    """
    ref = params['reference_generator']
    plants = build.build_plants(params['plant_simulator'])
    signal = build.build_signal(ref)
    count = build.sample_count(ref)
    t = np.arange(count) / ref['rate']
    u = np.repeat(np.asarray(signal(t), dtype=float)[:, None], len(plants), axis=1)
    y = np.empty_like(u)
    samples = range(count) if progress is None else progress(range(count), count)
    for k in samples:
        y[k] = plants.step(t[k], u[k])
    return plants.names, t, u, y
