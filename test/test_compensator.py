"""Tests of the inversion-free compensator (eq. (7)) and the paper's scenarios offline."""

import json
import math

import numpy as np
from preisach_ff.core import metrics
from preisach_ff.experiment import params_file, simulation
from preisach_ff.core.compensator import Compensator, CompensatorBank
from preisach_ff.core.preisach import gaussian, PreisachModel, uniform
import pytest

GAUSS = dict(mean=(0.2, -0.2), cov=[[0.15, 0.05], [0.05, 0.15]])


def drive(comp, t, r):
    """Run a compensator over samples; return (u, y*) arrays."""
    u, y = np.empty_like(t), np.empty_like(t)
    for k in range(len(t)):
        u[k] = comp.update(t[k], r[k])
        y[k] = comp.model_output
    return u, y


@pytest.mark.parametrize('gain, freq, method', [
    (1000.0, 2.0, 'explicit'), (1000.0, 20.0, 'implicit'),
    (6000.0, 10.0, 'explicit'), (6000.0, 50.0, 'implicit')])
def test_linear_loop_follows_error_transfer_function(gain, freq, method):
    """All weight on the diagonal: y* ~ u (A = 1), so e/r = E_l(jw) of eq. (8)."""
    model = PreisachModel(np.eye(400), mode='continuous')
    comp = Compensator(model, gain, method=method, max_step=1e-6)
    rate = 20000.0
    t = np.arange(0.0, 6.0 / freq, 1.0 / rate)
    r = 0.5 * np.sin(2 * math.pi * freq * t)
    u, y = drive(comp, t, r)
    keep = t >= 2.0 / freq
    e = (r - y)[keep]
    s, c = np.sin(2 * math.pi * freq * t[keep]), np.cos(2 * math.pi * freq * t[keep])
    measured = np.hypot(2 * np.mean(e * s), 2 * np.mean(e * c)) / 0.5
    w = 2 * math.pi * freq
    assert measured == pytest.approx(abs(1j * w / (1j * w + gain)), rel=0.03)


def test_explicit_and_implicit_agree_for_small_steps():
    w = gaussian(100, **GAUSS)
    rate = 20000.0
    t = np.arange(0.0, 1.0, 1.0 / rate)
    r = 0.8 * np.sin(2 * math.pi * 3.0 * t) * np.minimum(1.0, t * 2)
    u_exp, _ = drive(Compensator(PreisachModel(w, mode='continuous'), 6000.0, 'explicit',
                                 max_step=2e-6), t, r)
    u_imp, _ = drive(Compensator(PreisachModel(w, mode='continuous'), 6000.0, 'implicit'),
                     t, r)
    keep = t >= 0.01
    assert np.max(np.abs(u_exp - u_imp)[keep]) < 2e-3
    assert np.ptp(u_exp) > 0.5


def test_implicit_is_stable_far_beyond_the_explicit_limit():
    model = PreisachModel(uniform(200), mode='continuous')
    gain = 1e7                      # K dt = 1e4 at 1 kHz, K dt max_slope = 2e4 >> 2
    comp = Compensator(model, gain, method='implicit')
    t = np.arange(0.0, 2.0, 1e-3)
    r = 0.9 * np.sin(2 * math.pi * t)
    u, y = drive(comp, t, r)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
    assert np.max(np.abs(r - y)[t >= 0.01]) < 1e-3


def test_explicit_rejects_unstable_step():
    model = PreisachModel(uniform(50))
    slope = model.max_slope()
    with pytest.raises(ValueError, match='unstable') as err:
        Compensator(model, 6000.0, method='explicit', max_step=1e-3)
    text = str(err.value)
    assert '6000' in text and '0.001' in text and f'{2 / (6000 * slope):.6g}' in text
    comp = Compensator(model, 6000.0, method='explicit', max_step=1e-5)
    with pytest.raises(ValueError, match='unstable'):
        comp.configure(gain=1e6)
    assert comp.gain == 6000.0
    comp.configure(method='implicit')
    comp.configure(gain=1e6)            # stable for the implicit method
    assert comp.gain == 1e6


@pytest.mark.parametrize('density', ['uniform', 'gaussian'])
def test_paper_chirp_errors_within_section_iv_bounds(density):
    """Paper chirp, K = 6000, explicit h = 10 us: discrete vs continuous model and plant."""
    params = params_file.load_config(params_file.packaged_config(f'paper_{density}_chirp.yaml'))
    runs = {mode: simulation.simulate(simulation.apply_overrides(params, mode=mode, mesh=200))
            for mode in ('discrete', 'continuous')}
    edges = metrics.BAND_EDGES_HZ
    # |e| ~ |r| |E_l(j 2 pi nu)| with A = 1 (eq. (8)); the slope A of these loops dips
    # to about A = 1/4 away from reversals (where r' vanishes), hence the factor 4.
    # The discrete model adds its staircase: jumps of up to max_slope * cell width
    # in y*, and chattering of the loop across them.
    w = 2 * math.pi * np.array(edges[1:])
    bound = 4.0 * 0.9 * w / np.hypot(w, 6000.0)           # |r| |jw / (jw + K)|
    model = PreisachModel(uniform(200) if density == 'uniform' else gaussian(200, **GAUSS))
    stair = model.max_slope() * 2.0 / 200
    result = {mode: run.metrics() for mode, run in runs.items()}
    # The plant sees only the command samples, while the discrete model chatters across
    # relay thresholds between them: their memories drift apart by a few stairs more.
    slack = {'model_band_max_abs_error': 4 * stair, 'band_max_abs_error': 8 * stair}
    for key in ('band_max_abs_error', 'model_band_max_abs_error'):
        cont, disc = result['continuous'][key], result['discrete'][key]
        assert np.all(np.array(cont) <= bound + 1e-4), (key, cont)
        assert np.all(np.array(disc) <= bound + slack[key]), (key, disc)
        below_1hz = [k for k, hi in enumerate(edges[1:]) if hi <= 1.0]
        for k in below_1hz:
            assert cont[k] < disc[k], (key, k, cont[k], disc[k])


@pytest.mark.parametrize('method', ['explicit', 'implicit', 'inverse'])
def test_anti_windup(method):
    """
    A reference beyond reach holds the command at its limit; tracking resumes at once.

    The hold is long enough that an integrator winding up behind the limit would
    need far more than the 5 samples allowed to unwind: it would have gathered
    ``K sum(r - y*) dt`` beyond the limit and can lose at most ``K |r - y*| dt <=
    K (1.5 + 1) dt`` per sample (``y*`` stays in ``y_range``, ``|r| <= 1.5``).
    """
    gain, dt = 6000.0, 1e-3
    model = PreisachModel(uniform(100), mode='continuous', y_range=(-1.0, 1.0))
    comp = Compensator(model, gain, method=method, max_step=1e-5, limits=(-0.8, 0.8))
    t = np.arange(0.0, 1.5, dt)
    r = np.where((t > 0.3) & (t < 0.8), 1.5, 0.3 * np.sin(2 * math.pi * t))
    u, y = drive(comp, t, r)
    held = (t > 0.4) & (t < 0.8)
    assert np.all(u[held] == 0.8)                         # saturated, not wound up
    assert np.max(u) <= 0.8
    assert np.all(np.diff(y[held]) == 0.0)                # the model sits at H[0.8]
    windup = gain * np.sum((r - y)[held]) * dt
    assert windup / (gain * 2.5 * dt) > 50                # a wound-up integrator's unwinding
    back = int(np.argmax(t >= 0.8))
    assert np.all(np.abs(r - y)[back + 5:] < 5e-3)        # tracking within 5 samples


def test_inverse_baseline_is_exact_on_reachable_references():
    model = PreisachModel(gaussian(150, **GAUSS), mode='continuous')
    comp = Compensator(model, 1.0, method='inverse')
    rng = np.random.default_rng(4)
    t = np.arange(1, 2001) * 1e-3
    r = np.clip(np.cumsum(rng.normal(0.0, 0.05, t.size)), -0.9, 0.9)
    _, y = drive(comp, t, r)
    assert np.max(np.abs(r - y)[1:]) < 1e-12


@pytest.mark.parametrize('t, r', [(0.002, float('nan')), (0.002, float('inf')),
                                  (0.001, 0.1), (0.0005, 0.1)])
def test_bad_samples_raise_and_change_nothing(t, r):
    comp = Compensator(PreisachModel(uniform(20)), 6000.0, method='implicit')
    comp.update(0.0, 0.0)
    comp.update(0.001, 0.2)
    before = json.dumps(comp.snapshot())
    with pytest.raises(ValueError):
        comp.update(t, r)
    assert json.dumps(comp.snapshot()) == before


def test_snapshot_restore_and_reset():
    comp = Compensator(PreisachModel(uniform(30), mode='continuous'), 6000.0, 'implicit')
    t = np.arange(0, 400) * 1e-3
    r = 0.7 * np.sin(2 * math.pi * 2 * t)
    drive(comp, t[:200], r[:200])
    state = json.loads(json.dumps(comp.snapshot()))
    u_tail, _ = drive(comp, t[200:], r[200:])
    comp.restore(state)
    u_again, _ = drive(comp, t[200:], r[200:])
    assert np.array_equal(u_tail, u_again)
    comp.reset()
    assert comp.command == 0.0 and comp.time is None


def test_resync_holds_the_command():
    comp = Compensator(PreisachModel(uniform(30)), 6000.0, 'implicit')
    drive(comp, np.array([0.0, 0.001, 0.002]), np.array([0.0, 0.2, 0.3]))
    held = comp.command
    comp.resync()
    assert comp.update(5.0, 0.9) == held
    assert comp.update(5.001, 0.9) != held


def test_bank_channels_are_independent_and_atomic():
    bank = CompensatorBank({
        'a': Compensator(PreisachModel(uniform(20)), 6000.0, 'implicit'),
        'b': Compensator(PreisachModel(gaussian(20, **GAUSS)), 100.0, 'implicit',
                         limits=(-0.5, 0.5)),
    })
    bank.update(0.0, {'a': 0.0, 'b': 0.0})
    ua, ub = bank.update(0.001, {'a': 0.4, 'b': 0.4})
    assert ua != ub
    before = [c.snapshot() for c in bank.channels.values()]
    with pytest.raises(ValueError, match='finite'):
        bank.update(0.002, {'a': 0.1, 'b': float('nan')})
    with pytest.raises(ValueError, match='lacks'):
        bank.update(0.002, {'a': 0.1})
    assert [c.snapshot() for c in bank.channels.values()] == before


def test_live_limit_change_clamps_the_command():
    comp = Compensator(PreisachModel(uniform(20)), 6000.0, 'implicit')
    drive(comp, np.arange(0, 100) * 1e-3, np.full(100, 0.9))
    assert comp.command > 0.5
    comp.configure(limits=(-0.5, 0.5))
    assert comp.command == 0.5 and comp.saturated
    with pytest.raises(ValueError, match='min < max'):
        comp.configure(limits=(0.5, -0.5))
