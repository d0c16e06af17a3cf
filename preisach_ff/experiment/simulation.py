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

from . import build, contract, schema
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

    A plant drift (``density_after``, ``change_at``) swaps the plants' models
    at the first sample at or after ``change_at``; an ``online_identifier``
    section runs the identifier on the commands and outputs as the node does,
    every swap it asks for going to the compensator bank as the parameter set
    on the node would (:func:`.build.swapped_models`, ``Bank.swap``) at the end
    of the chunk of samples in which its refit fell due.

    Parameters
    ----------
    params : dict
        Validated parameters ``{node: values}``, as from :func:`.params_file.load_config`.
    progress : callable, optional
        ``progress(iterable, total)`` wrapper for a progress bar (e.g. tqdm).

    Returns
    -------
    Run
        With ``models``: the model announcements (:func:`.contract.model_event`).

    """
    comp, plant_cfg, ref = (params[n] for n in schema.NODES)
    if plant_cfg['channels'] != comp['channels']:
        raise schema.ConfigError('plant_simulator', 'channels',
                                 f'must equal the compensator channels {comp["channels"]}')
    bank = build.build_bank(comp)
    plants = build.build_plants(plant_cfg)
    drift = build.plant_drift(plant_cfg)
    signal = build.build_signal(ref, bank.names)
    count = build.sample_count(ref)
    t = np.arange(count) / ref['rate']
    identifier = None
    if params.get('online_identifier') is not None:
        from .online_identifier import OnlineIdentifier
        identifier = OnlineIdentifier(params['online_identifier'], comp, ref['rate'])
        columns = identifier.columns
    names = bank.names
    r = np.array(build.reference(signal, t, len(names)))
    u, y_model, y = (np.empty_like(r) for _ in range(3))
    edges = set(range(0, count, _CHUNK))
    change = None if drift is None else int(np.searchsorted(t, drift.at - 1e-9))
    if change is not None and change < count:
        edges.add(change)
    edges = sorted(edges)
    chunks = list(zip(edges, edges[1:] + [count]))
    if progress is not None:
        chunks = progress(chunks, len(chunks))
    models = [_announcement(comp, bank, 0, None)]
    start = time.perf_counter()
    for k, end in chunks:
        if drift is not None and k == change:
            plants.swap(drift.models)
        u[k:end], y_model[k:end], y[k:end] = bank.run_loop(plants, t[k:end], r[k:end])
        if identifier is None:
            continue
        for name in identifier.add(t[k:end], u[k:end, columns], y[k:end, columns]):
            refit = identifier.refit(name, compensator=comp)
            if refit.swap:      # each channel's swap alone, as the node requests it
                proposed = schema.validate('compensator', {**comp, **refit.keys})
                bank.swap(build.swapped_models(comp, proposed),
                          transfer_time=proposed['swap_time'])
                comp = proposed
                identifier.applied(refit.keys)
                models.append(_announcement(comp, bank, len(models),
                                            int(round(t[end - 1] * 1e9))))
    if identifier is not None:
        identifier.close()
    wall = time.perf_counter() - start
    freq = signal.frequency(t) if hasattr(signal, 'frequency') else None
    return Run(names, t, r, u, y_model, y, freq, run_info(params), wall, models=models)


def _announcement(values, bank, swaps, since_ns):
    """Return the model announcement of the bank's running models."""
    return contract.model_event(swaps, since_ns, {
        name: dict(build.model_values(values, name), digest=c.model.digest)
        for name, c in bank.channels.items()})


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
    signal = build.build_signal(ref, plants.names)
    count = build.sample_count(ref)
    t = np.arange(count) / ref['rate']
    u = np.array(build.reference(signal, t, len(plants)))
    y = np.empty_like(u)
    samples = range(count) if progress is None else progress(range(count), count)
    for k in samples:
        y[k] = plants.step(t[k], u[k])
    return plants.names, t, u, y
