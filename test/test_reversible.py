"""Tests of the reversible part ``y = H[u] + R(u)`` in the operator, compensator and plant."""

import collections
import json
import os

from helpers import commands
from helpers.independent import brute_force, reversible_by_hand
import numpy as np
from preisach_ff.core import density
from preisach_ff.core.compensator import Compensator, CompensatorBank, InvalidSetting
from preisach_ff.core.plant import Plant
from preisach_ff.core.preisach import check_reversible, gaussian, PreisachModel, uniform
import pytest

U_RANGE, Y_RANGE = (0.0, 2.0), (-3.0, 5.0)
PIECES = [0.1, 0.3, 0.05, 0.2]      # rho = 0.65


def _path(rng, count=600):
    return np.cumsum(rng.normal(0.0, 0.12, count)) % 2.4 - 0.2


def test_discrete_output_is_the_relays_plus_r():
    rng = np.random.default_rng(3)
    w = density.validate(rng.random((12, 12)))
    u = _path(rng)
    model = PreisachModel(w, 'discrete', U_RANGE, Y_RANGE, reversible=PIECES)
    x = np.clip((2.0 * u - 2.0) / 2.0, -1.0, 1.0)
    relays = brute_force(w, x)                  # the hysteresis in [-1, 1]
    expect = 1.0 + 4.0 * (1.0 - 0.65) * relays + reversible_by_hand(u, PIECES, U_RANGE, Y_RANGE)
    assert np.max(np.abs(model.run(u) - expect)) < 1e-12
    stepped = PreisachModel(w, 'discrete', U_RANGE, Y_RANGE, reversible=PIECES)
    assert np.max(np.abs([stepped.step(v) - e for v, e in zip(u, expect)])) < 1e-12
    assert abs(stepped.output - expect[-1]) < 1e-12


def test_continuous_output_and_saturation():
    rng = np.random.default_rng(4)
    w = gaussian(20, (0.2, -0.2), ((0.1, 0.02), (0.02, 0.1)))
    u = _path(rng)
    pure = PreisachModel(w, 'continuous').run(np.clip(u - 1.0, -1.0, 1.0))
    model = PreisachModel(w, 'continuous', U_RANGE, Y_RANGE, reversible=PIECES)
    expect = 1.0 + 4.0 * (1.0 - 0.65) * pure + reversible_by_hand(u, PIECES, U_RANGE, Y_RANGE)
    assert np.max(np.abs(model.run(u) - expect)) < 1e-12
    assert model.step(5.0) == pytest.approx(5.0, abs=1e-12)     # saturation: range ends
    assert model.step(-5.0) == pytest.approx(-3.0, abs=1e-12)
    assert model.reversible_share == pytest.approx(0.65)


def test_max_slope_adds_the_steepest_piece_and_bounds_the_output():
    rng = np.random.default_rng(5)
    w = uniform(30)
    pure = PreisachModel(w, 'continuous', U_RANGE, Y_RANGE)
    model = PreisachModel(w, 'continuous', U_RANGE, Y_RANGE, reversible=PIECES)
    steepest = 0.3 * 8.0 / 0.5      # a piece of 0.3 of the range 8 over 0.5 input units
    assert model.max_slope() == pytest.approx((1 - 0.65) * pure.max_slope() + steepest)
    u = _path(rng, 3000)
    y = model.run(u)
    ratio = np.abs(np.diff(y)) / np.maximum(np.abs(np.diff(u)), 1e-300)
    assert ratio.max() <= model.max_slope() * (1 + 1e-9)
    assert ratio.max() >= 0.8 * model.max_slope()       # nearly attained


def test_without_r_every_model_is_as_before():
    rng = np.random.default_rng(6)
    w = gaussian(16, (0.1, -0.1), ((0.1, 0.0), (0.0, 0.1)))
    u = _path(rng)
    for mode in ('discrete', 'continuous'):
        plain = PreisachModel(w, mode, U_RANGE, Y_RANGE)
        zero = PreisachModel(w, mode, U_RANGE, Y_RANGE, reversible=[0.0, 0.0])
        assert zero.reversible is None and zero.max_slope() == plain.max_slope()
        assert np.array_equal(plain.run(u), zero.run(u))
        assert 'reversible' not in plain.snapshot() and plain.snapshot() == zero.snapshot()


@pytest.mark.parametrize('mode', ['continuous', 'discrete'])
def test_branch_solver_includes_r(mode):
    """Solve a x + c Z(x) = d on the branch of H + R: the root, or the sign change at a jump."""
    rng = np.random.default_rng(7)
    model = PreisachModel(gaussian(24, (0.2, -0.2), ((0.1, 0.03), (0.03, 0.1))), mode,
                          reversible=PIECES)
    checked = collections.Counter()
    for _ in range(300):
        model.step(rng.uniform(-1.1, 1.1))
        before = model.snapshot()
        x0 = model.input
        a, c, d = rng.choice([0.0, 1.0]), 10 ** rng.uniform(-2, 2), rng.uniform(-3, 3)
        x = model.solve_normalized(a, c, d)
        assert model.snapshot() == before

        def f(v):
            z = model.step_normalized(v)
            model.restore(before)
            return a * v + c * z
        tol = 1e-12 * (1 + abs(d))
        if not -1.0 < x < 1.0:            # the root lies beyond the bound
            checked['bound'] += 1
            assert (f(x) <= d + tol) if x == 1.0 else (f(x) >= d - tol)
            continue
        checked['root'] += 1
        if mode == 'continuous':
            assert abs(f(x) - d) <= 1e-10 * (1 + abs(d))
        # F is non-decreasing along the branch: d lies between its values either side
        below, above = x - 1e-9, x + 1e-9
        if (below > x0) == (x > x0):      # between the present input and the root
            checked['below'] += 1
            assert f(below) <= d + tol
        if (above > x0) == (x > x0):
            checked['above'] += 1
            assert f(above) >= d - tol
    assert len(checked) == 4 and min(checked.values()) >= 30, checked


def test_implicit_and_inverse_solve_the_whole_output():
    w = gaussian(20, (0.2, -0.2), ((0.1, 0.02), (0.02, 0.1)))
    t = np.arange(2000) * 1e-3
    r = 1.0 + 3.0 * np.sin(2 * np.pi * 1.3 * t)
    for method in ('implicit', 'inverse'):
        comp = Compensator(PreisachModel(w, 'continuous', U_RANGE, Y_RANGE,
                                         reversible=PIECES), 6000.0, method=method,
                           initial_command=1.0)
        worst, inside = 0.0, 0
        for k, (tk, rk) in enumerate(zip(t, r)):
            before = comp.command
            u = comp.update(tk, rk)
            if k and 1e-9 < u < 2.0 - 1e-9:     # off the command limits: the exact root
                inside += 1
                y = comp.model_output
                residual = (u + 1e-3 * 6000.0 * (y - rk) - before if method == 'implicit'
                            else y - rk)
                worst = max(worst, abs(residual))
        assert worst < 1e-11 and inside > 1000, (worst, inside)
        assert comp.model_output == comp.model.output


def test_explicit_bound_uses_the_slope_of_h_plus_r():
    model = PreisachModel(uniform(40), 'continuous', U_RANGE, Y_RANGE, reversible=[0.9])
    slope = model.max_slope()
    assert slope == pytest.approx(0.1 * PreisachModel(uniform(40), 'continuous', U_RANGE,
                                                      Y_RANGE).max_slope() + 0.9 * 8.0 / 2.0)
    Compensator(model, 6000.0, 'explicit', max_step=1.9 / (6000.0 * slope))
    with pytest.raises(InvalidSetting, match='unstable'):
        Compensator(model, 6000.0, 'explicit', max_step=2.1 / (6000.0 * slope))


def test_bank_and_plants_with_and_without_r_match_single_channels():
    w = gaussian(16, (0.2, -0.2), ((0.1, 0.02), (0.02, 0.1)))
    t = np.arange(800) * 1e-3
    refs = np.column_stack([1.0 + 3.0 * np.sin(2 * np.pi * 2.0 * t),
                            1.0 + 2.0 * np.cos(2 * np.pi * 1.0 * t)])

    def comps():
        return {'a': Compensator(PreisachModel(w, 'continuous', U_RANGE, Y_RANGE,
                                               reversible=PIECES), 6000.0, 'implicit'),
                'b': Compensator(PreisachModel(w, 'continuous', U_RANGE, Y_RANGE), 6000.0,
                                 'explicit', max_step=1e-5)}
    alone = comps()
    bank = CompensatorBank(comps())
    for tk, rk in zip(t, refs):
        got = bank.update_array(tk, rk)
        assert got == [alone['a'].update(tk, rk[0]), alone['b'].update(tk, rk[1])]
    plant = Plant(PreisachModel(w, 'discrete', U_RANGE, Y_RANGE, reversible=PIECES))
    u = np.linspace(0.0, 2.0, 50)
    expect = PreisachModel(w, 'discrete', U_RANGE, Y_RANGE, reversible=PIECES).run(u)
    assert np.allclose([plant.step(k * 1e-3, v) for k, v in enumerate(u)], expect,
                       atol=1e-12, rtol=0)


def test_snapshot_carries_r_and_refuses_another():
    w = uniform(10)
    model = PreisachModel(w, 'continuous', reversible=PIECES)
    model.run([0.3, -0.2, 0.1])
    state = json.loads(json.dumps(model.snapshot()))
    assert state['reversible'] == PIECES
    again = PreisachModel(w, 'continuous', reversible=PIECES)
    again.restore(state)
    assert again.output == model.output
    for other in (None, [0.1, 0.3, 0.05, 0.25]):
        with pytest.raises(ValueError, match='reversible part'):
            PreisachModel(w, 'continuous', reversible=other).restore(state)


@pytest.mark.parametrize('pieces, reason', [
    ([0.5, -0.1], 'decreases on piece 1'),
    ([0.6, 0.5], 'share 1.1 must be < 1'),
    ([0.1, float('nan')], 'finite'),
])
def test_bad_reversible_part_is_refused(pieces, reason):
    with pytest.raises(ValueError, match=reason):
        check_reversible(pieces)


def _simulate(tmp_path, extra):
    cfg = tmp_path / 'extra.yaml'
    cfg.write_text(extra)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return commands.in_process('simulate',
                               os.path.join(root, 'config', 'paper_uniform_chirp.yaml'), cfg,
                               '--out', tmp_path / 'out', '--quiet')


def test_hand_written_decreasing_r_or_negative_density_is_refused(tmp_path):
    proc = _simulate(tmp_path, 'plant_simulator:\n  ros__parameters:\n'
                     '    reversible: [0.3, -0.1, 0.2]\n')
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert 'plant_simulator.reversible' in lines[0] and 'non-decreasing' in lines[0]
    w = uniform(8)
    w[5, 2] = -0.01
    np.save(tmp_path / 'bad.npy', w)
    proc = _simulate(tmp_path, f'compensator:\n  ros__parameters:\n    mesh: 8\n'
                     f'    density: {tmp_path / "bad.npy"}\n')
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert 'compensator.density' in lines[0] and 'negative weight' in lines[0]
