"""
Live model swaps at the core level and the drift scenario offline (issue 21).

The oracle of the memory carried over is an independent brute-force relay model
(every relay of the mesh switched by the whole input path); the bumpless target
compares the largest command step of a run with a swap to the same run without.
The drift scenario (three 180 s runs, one with the online identifier's refits:
half a minute of CPU) is marker ``slow``: in ``make test``, not ``make test-fast``.
"""

import dataclasses
import json
import os

from helpers import independent
from helpers.ros_harness import REPO_ROOT
import numpy as np
from preisach_ff.core import density
from preisach_ff.core.compensator import Compensator, CompensatorBank
from preisach_ff.core.plant import Plant, PlantBank
from preisach_ff.core.preisach import PreisachModel
from preisach_ff.experiment import params_file, simulation
import pytest

DRIFT = os.path.join(REPO_ROOT, 'config', 'drift.yaml')


def relays(weights, path):
    """Return the normalized output of the relays of ``weights`` after the input ``path``."""
    return float(independent.brute_force(weights, path)[-1])


def chirp(t):
    return 0.85 * np.sin(2 * np.pi * (0.3 * t + 0.25 * t * t)) * (0.6 + 0.4 * np.cos(0.9 * t))


def bank(weights, mode='continuous'):
    model = PreisachModel(weights, mode=mode)
    return CompensatorBank({'a': Compensator(model, 6000.0, method='implicit')})


OLD = density.gaussian(40, [0.2, -0.2], [[0.15, 0.05], [0.05, 0.15]])
NEW = density.gaussian(30, [0.35, -0.05], [[0.08, 0.02], [0.02, 0.12]])


def test_memory_carried_and_output_of_the_new_model():
    """After a swap y* is the new model's output for the same input history (brute force)."""
    comp = bank(OLD)
    t = np.arange(1, 3001) * 1e-3
    path = [0.0]                                   # the initial command, from saturation
    for tk in t:
        path.append(comp.update(tk, {'a': chirp(tk)})[0])
    new = PreisachModel(NEW, mode='discrete')
    comp.swap({'a': new}, transfer_time=0.5)
    expected = relays(NEW, path)
    assert comp.model_outputs[0] == pytest.approx(expected, abs=1e-12)
    assert comp.commands[0] == path[-1]                       # the integrator carried over
    # the old model's memory was not the new one's output: the swap moved y*
    assert abs(relays(NEW, path) - relays(density.resample(OLD, 30), path)) > 1e-3
    # the memory goes on: later steps still match the relays over the whole path
    for tk in t[-1] + np.arange(1, 1001) * 1e-3:
        path.append(comp.update(tk, {'a': chirp(tk)})[0])
    assert comp.model_outputs[0] == pytest.approx(relays(NEW, path), abs=1e-12)


def _run(swap_at=None, transfer_time=1.0, weights=OLD):
    comp = bank(weights)
    plant = PlantBank({'a': Plant(PreisachModel(NEW, mode='continuous'))})
    t = np.arange(1, 8001) * 1e-3
    r = chirp(t)[:, None]
    if swap_at is None:
        return comp.run_loop(plant, t, r)[0][:, 0]
    first = comp.run_loop(plant, t[:swap_at], r[:swap_at])[0][:, 0]
    comp.swap({'a': PreisachModel(NEW, mode='continuous')}, transfer_time=transfer_time)
    return np.r_[first, comp.run_loop(plant, t[swap_at:], r[swap_at:])[0][:, 0]]


def test_swap_is_bumpless():
    """
    The largest command step with a swap is within 10 % of the same run without one.

    Without the swap the run has the old model throughout, or the new one: the
    loop's normal steps are those of either (a steeper model takes larger steps).
    """
    settle = 200                            # the start from saturation is no loop step
    plain = max(np.abs(np.diff(_run(weights=w)[settle:])).max() for w in (OLD, NEW))
    swapped = _run(4000)
    assert np.abs(np.diff(swapped[settle:])).max() <= 1.1 * plain
    # at once (no transfer) the same swap steps the command: the target can fail
    jump = np.abs(np.diff(_run(4000, transfer_time=0.0)[settle:])).max()
    assert jump > 1.1 * plain


def test_refused_swap_keeps_the_running_model():
    """A model whose range leaves the present command outside is refused; nothing changes."""
    comp = bank(OLD)
    for k in range(1, 500):
        comp.update(k * 1e-3, {'a': 0.5})
    before = comp.channels['a'].snapshot()
    digest = comp.channels['a'].model.digest
    narrow = PreisachModel(NEW, u_range=(-2.0, comp.commands[0] - 0.1))
    with pytest.raises(ValueError, match='the command would jump'):
        comp.swap({'a': narrow})
    assert comp.channels['a'].model.digest == digest
    assert comp.channels['a'].snapshot() == before


def test_snapshot_after_swap_belongs_to_the_new_model():
    """The state after a swap restores into the new model only (digest checked)."""
    comp = bank(OLD)
    for k in range(1, 300):
        comp.update(k * 1e-3, {'a': chirp(k * 1e-3)})
    comp.swap({'a': PreisachModel(NEW, mode='continuous')})
    state = json.loads(json.dumps(comp.snapshot()))
    with pytest.raises(ValueError, match='another mesh, mode or density'):
        bank(OLD).restore(state)
    again = bank(NEW)
    again.restore(state)
    assert again.commands[0] == comp.commands[0]
    assert again.channels['a'].transfer_offset == comp.channels['a'].transfer_offset != 0.0


#: One xdist worker takes the whole module (make test: --dist loadgroup): the drift runs,
#: module-scoped, is made once.
pytestmark = pytest.mark.xdist_group('model_swap')


@pytest.fixture(scope='module')
def drift_runs(tmp_path_factory):
    """Run the drift scenario three ways: identifier on, off, the after model from the start."""
    params = params_file.load_config(DRIFT)
    params['online_identifier']['out_dir'] = str(tmp_path_factory.mktemp('ident'))
    on = simulation.simulate(params)
    off_params = {k: v for k, v in params.items() if k != 'online_identifier'}
    off = simulation.simulate(off_params)
    plant = params['plant_simulator']
    true = dict(off_params, compensator=dict(
        params['compensator'], density=plant['density_after'],
        reversible=plant['reversible_after']))
    return on, off, simulation.simulate(true), plant['change_at'], params


def _worst(run, a, b):
    sl = (run.t >= a) & (run.t < b)
    return float(np.max(np.abs(run.r[sl, 0] - run.y[sl, 0])))


def _until_swap(run, swaps, after=3.0):
    """Return the first samples of ``run``, to ``after`` s past its ``swaps``-th swap."""
    since = [json.loads(m)['since_ns'] for m in run.models]
    end = (since[swaps] - run.stamp0_ns) * 1e-9 + after
    n = int(np.searchsorted(run.t, end, side='right'))
    assert n < len(run.t), 'the run ends before that'
    kept = [m for m, ns in zip(run.models, since) if ns is None or ns - run.stamp0_ns
            < run.t[n - 1] * 1e9]
    return dataclasses.replace(
        run, t=run.t[:n], r=run.r[:n], u=run.u[:n], y_model=run.y_model[:n], y=run.y[:n],
        frequency=None if run.frequency is None else run.frequency[:n], models=kept)


@pytest.mark.slow
def test_swaps_recorded_and_read_back_per_model(drift_runs, tmp_path):
    """
    The offline recording of the identifier's run holds its swaps; analyze reads them.

    The run up to just after its second swap (three models): writing and reading
    are the same for every sample, the swaps are what is checked here.
    """
    from preisach_ff.io import recording
    on = _until_swap(drift_runs[0], 2)
    assert len(on.models) == 3 and len(on.t) < len(drift_runs[0].t)
    path = recording.write_run(tmp_path / 'run.mcap', on)
    back = recording.read_run(path)
    assert back.models == on.models and len(back.models) > 1
    spans = back.per_model()
    assert [s['swaps'] for s in spans] == list(range(len(on.models)))
    assert sum(s['samples'] for s in spans) == len(on.t)
    since = json.loads(on.models[1])['since_ns']
    assert spans[1]['t_from'] == pytest.approx(since * 1e-9 + 1e-3)


@pytest.mark.slow
def test_drift_scenario_targets(drift_runs):
    """Issue 21's drift targets, offline (deterministic): the identifier catches up."""
    on, off, true, change, params = drift_runs
    # the drift makes the old model's error more than 10x the true model's
    assert _worst(off, change + 80, change + 120) > 10 * _worst(true, change + 80, change + 120)
    worst_on = _worst(on, change + 80, change + 120)
    worst_true = _worst(true, change + 80, change + 120)
    assert worst_on <= max(1.5 * worst_true, worst_true + 2e-3)
    assert worst_on <= 0.5 * _worst(off, change + 80, change + 120)
    # before the change the identifier makes nothing worse
    assert _worst(on, 10.0, change) <= _worst(off, 10.0, change) + 1e-3
    assert len(on.models) > 1 and len(off.models) == 1
    report = json.load(open(os.path.join(params['online_identifier']['out_dir'],
                                         'report.json')))
    assert report['swaps'] == len(on.models) - 1
    # the candidate files of a swap load as parameters
    swapped = [r for r in report['refits'] if r['swap']]
    doc = params_file.load_config(swapped[-1]['files']['yaml'])
    assert doc['compensator']['mesh'] == params['compensator']['mesh']
