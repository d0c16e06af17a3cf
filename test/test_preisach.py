"""
Tests of the Preisach operator against a brute-force simulation of every relay.

The brute force is ``helpers.independent.brute_force``: every relay of eq. (3) switched
by hand, written without the package.
"""

import collections
import json
import math

from helpers.independent import brute_force
import numpy as np
from preisach_ff.core import density
from preisach_ff.core.preisach import gaussian, PreisachModel, uniform
import pytest


def densities(n, rng):
    return {
        'uniform': uniform(n),
        'gaussian': gaussian(n, (0.2, -0.2), [[0.15, 0.05], [0.05, 0.15]]),
        'random': density.validate(rng.random((n, n))),
    }


def sequences(n, rng):
    t = np.linspace(0.0, 2.0, 400)
    zig = np.concatenate([np.linspace(0.0, a, 15) for a in (0.2, -0.4, 0.6, -0.8, 1.0, -1.2)])
    return {
        'random_walk': np.clip(np.cumsum(rng.normal(0.0, 0.08, 400)), -1.3, 1.3),
        'zigzag_growing': zig,
        'zigzag_shrinking': zig[::-1],
        'chirp': 0.9 * np.sin(2 * math.pi * (0.5 * t + 2.0 * t * t)),
        'repeated': np.repeat(rng.uniform(-1.0, 1.0, 60), 4),
        'jumps_saturating': rng.uniform(-1.5, 1.5, 200),
        'thresholds': rng.choice(density.centers(n), 200),
    }


@pytest.mark.parametrize('n', [1, 2, 7, 50, pytest.param(400, marks=pytest.mark.slow)])
def test_discrete_equals_brute_force(n):
    rng = np.random.default_rng(n)
    seqs = sequences(n, rng)
    if n == 400:   # the full set takes long in brute force; the walk and zigzags suffice
        seqs = {k: seqs[k] for k in ('random_walk', 'zigzag_growing', 'thresholds')}
    for name, weights in densities(n, rng).items():
        for seq_name, seq in seqs.items():
            model = PreisachModel(weights)
            got = model.run(seq)
            want = brute_force(model.weights, seq)
            assert np.max(np.abs(got - want)) <= 1e-12, (n, name, seq_name)


def test_positive_initial_state_and_ranges_map_affinely():
    rng = np.random.default_rng(3)
    w = density.validate(rng.random((9, 9)))
    u = rng.uniform(-1.2, 1.2, 300)
    model = PreisachModel(w, initial='positive', u_range=(0.0, 10.0), y_range=(-5.0, 15.0))
    got = model.run(5.0 + 5.0 * u)
    want = brute_force(model.weights, u, initial=1.0)
    assert np.max(np.abs(got - (5.0 + 10.0 * want))) <= 1e-11


def test_saturation_gives_range_ends():
    model = PreisachModel(gaussian(40, (0.1, -0.3), [[0.2, 0.0], [0.0, 0.1]]),
                          y_range=(2.0, 7.0))
    assert model.step(1.0) == pytest.approx(7.0, abs=1e-12)
    assert model.step(-1.0) == pytest.approx(2.0, abs=1e-12)
    assert model.step(5.0) == pytest.approx(7.0, abs=1e-12)


def test_wiping_out_property():
    model = PreisachModel(uniform(50), mode='continuous')
    model.run([0.8, -0.6])
    reference = model.snapshot()
    y_at = model.step(0.5)
    model.run([-0.2, 0.3, -0.1, 0.2])          # inner minor loops
    model.run([0.5])
    assert model.output == pytest.approx(y_at, abs=1e-12)
    # rising above the 0.8 maximum wipes out every reversal after it
    y_after_loops = model.step(0.9)
    assert len(model.reversals) == 1
    model.restore(reference)
    assert model.step(0.9) == pytest.approx(y_after_loops, abs=1e-12)   # the loops left no trace
    history = [0.8, -0.6, 0.5, -0.2, 0.3, -0.1, 0.2, 0.5, 0.9]
    relays = PreisachModel(uniform(50))
    relays.run(history[:-1])
    assert relays.step(0.9) == pytest.approx(brute_force(relays.weights, history)[-1], abs=1e-12)


def test_congruency_of_minor_loops():
    model_a = PreisachModel(gaussian(60, (0.2, -0.2), [[0.15, 0.05], [0.05, 0.15]]),
                            mode='continuous')
    model_b = PreisachModel(model_a.weights, mode='continuous')
    model_a.run([0.9, -0.3])           # two different histories that end at the same input
    model_b.run([0.4, -0.9, 0.1, -0.3])
    loop = [0.2, -0.3, 0.2, -0.3]      # the same minor loop between the same extrema
    ya, yb = model_a.run(loop), model_b.run(loop)
    shift = ya - yb
    assert np.ptp(shift) <= 1e-12      # congruent: loops differ by a vertical shift only
    assert abs(shift[0]) > 1e-3        # ... and the histories do differ


def test_rate_independence():
    rng = np.random.default_rng(5)
    model = PreisachModel(density.validate(rng.random((20, 20))), mode='continuous')
    extrema = [0.0, 0.5, -0.7, 0.3, -0.2, 0.9]
    segments = list(zip(extrema[:-1], extrema[1:]))
    coarse = np.concatenate([np.linspace(a, b, 5)[1:] for a, b in segments])
    fine = np.concatenate([np.linspace(a, b, 97)[1:] for a, b in segments])
    y_coarse = model.run(coarse)
    model.reset()
    y_fine = model.run(fine)
    # the coarse samples are every 24th fine sample of the same path
    same = [s * 96 + 24 * j - 1 for s in range(len(segments)) for j in range(1, 5)]
    assert np.max(np.abs(fine[same] - coarse)) <= 1e-15
    assert np.max(np.abs(y_fine[same] - y_coarse)) <= 1e-12


@pytest.mark.parametrize('n', [3, 25, 100])
def test_continuous_is_lipschitz_with_max_slope(n):
    rng = np.random.default_rng(n)
    for weights in densities(n, rng).values():
        model = PreisachModel(weights, mode='continuous')
        u = np.clip(np.cumsum(rng.normal(0.0, 2e-3, 20000)), -1.0, 1.0)
        du, dy = np.diff(u), np.diff(model.run(u))
        assert np.all(np.abs(dy) <= model.max_slope() * np.abs(du) * (1 + 1e-9) + 1e-15)


def test_max_slope_is_attained_for_uniform():
    model = PreisachModel(uniform(200), mode='continuous')
    model.step(0.999)
    y0 = model.output
    assert (model.step(1.0) - y0) / 0.001 == pytest.approx(model.max_slope(), rel=1e-2)
    assert model.max_slope() == pytest.approx(2.0, rel=1e-12)


def test_continuous_equals_discrete_on_cell_edges():
    rng = np.random.default_rng(11)
    for n in (1, 4, 13, 64):
        edges = density.edges(n)
        seq = rng.choice(edges, 500)
        for weights in densities(n, rng).values():
            discrete = PreisachModel(weights).run(seq)
            continuous = PreisachModel(weights, mode='continuous').run(seq)
            assert np.max(np.abs(discrete - continuous)) <= 1e-12


def test_continuous_converges_to_discrete_as_mesh_grows():
    t = np.linspace(0.0, 3.0, 3000)
    u = 0.9 * np.sin(2 * math.pi * t) * (0.3 + 0.7 * t / 3.0)
    gaps = []
    for n in (10, 40, 160):
        w = gaussian(n, (0.2, -0.2), [[0.15, 0.05], [0.05, 0.15]])
        gaps.append(np.max(np.abs(PreisachModel(w).run(u)
                                  - PreisachModel(w, mode='continuous').run(u))))
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 0.3 * gaps[0]


def test_demagnetized_state_is_symmetric_zero_for_uniform():
    model = PreisachModel(uniform(100), initial='demagnetized')
    assert abs(model.output) < 0.02
    assert model.input == 0.0


@pytest.mark.parametrize('mode', ['discrete', 'continuous'])
def test_snapshot_restore_round_trip_through_json(mode):
    rng = np.random.default_rng(2)
    model = PreisachModel(uniform(30), mode=mode)
    model.run(rng.uniform(-1, 1, 50))
    state = json.loads(json.dumps(model.snapshot()))
    tail = rng.uniform(-1, 1, 80)
    want = model.run(tail)
    other = PreisachModel(uniform(30), mode=mode)
    other.restore(state)
    assert np.array_equal(other.run(tail), want)


def _clipped_area(a0, a1, b0, b1):
    """Area of ``[a0, a1] x [b0, b1]`` with ``b <= a``: the integral of a piecewise line."""
    if a1 <= a0 or b1 <= b0:
        return 0.0
    a = np.unique(np.clip([a0, a1, b0, b1], a0, a1))        # the kinks of the height
    height = np.clip(a - b0, 0.0, b1 - b0)
    return float(np.sum(0.5 * (height[1:] + height[:-1]) * np.diff(a)))


def everett_by_area(weights, alpha, beta):
    """
    Everett function of the continuous model, cell by cell from areas (eq. (5)).

    Each cell's weight is spread evenly over its part of ``a >= b``; the triangle
    ``beta <= b <= a <= alpha`` takes the share of that part it covers.
    """
    n = weights.shape[0]
    e = density.edges(n)
    total = 0.0
    for i in range(n):
        for j in range(i + 1):
            if weights[i, j] == 0.0:
                continue
            cell = _clipped_area(e[i], e[i + 1], e[j], e[j + 1])
            part = _clipped_area(e[i], min(e[i + 1], alpha), max(e[j], beta), e[j + 1])
            total += weights[i, j] * part / cell
    return total


def test_everett_function():
    model = PreisachModel(uniform(10), mode='continuous')
    assert model.everett(1.0, -1.0) == pytest.approx(1.0, abs=1e-12)
    assert model.everett(-0.5, 0.5) == 0.0
    # uniform weights, 0 a cell edge: the 15 of the 55 cells above it (5 on the diagonal)
    assert model.everett(1.0, 0.0) == pytest.approx(15 / 55, abs=1e-12)
    rng = np.random.default_rng(12)
    for weights in (gaussian(12, (0.2, -0.2), [[0.15, 0.05], [0.05, 0.15]]),
                    density.validate(rng.random((7, 7)))):
        model = PreisachModel(weights, mode='continuous')
        for _ in range(40):
            beta, alpha = np.sort(rng.uniform(-1.0, 1.0, 2))
            assert model.everett(alpha, beta) == pytest.approx(
                everett_by_area(model.weights, alpha, beta), abs=1e-12), (alpha, beta)


@pytest.mark.parametrize('bad', [float('nan'), float('inf'), -float('inf')])
def test_non_finite_input_raises_and_keeps_memory(bad):
    model = PreisachModel(uniform(8))
    model.run([0.5, -0.2])
    before = model.snapshot()
    with pytest.raises(ValueError, match='finite'):
        model.step(bad)
    with pytest.raises(ValueError, match='finite'):
        model.run([0.1, bad])
    assert model.snapshot() == before


@pytest.mark.parametrize('weights, message', [
    (np.ones((3, 4)), 'square'),
    (np.ones(5), 'square'),
    (-np.ones((3, 3)), 'negative'),
    (np.zeros((3, 3)), 'all zero'),
    (np.full((3, 3), np.nan), 'non-finite'),
])
def test_bad_density_is_rejected(weights, message):
    with pytest.raises(ValueError, match=message):
        PreisachModel(weights)


@pytest.mark.parametrize('kwargs, message', [
    ({'mode': 'linear'}, 'mode'),
    ({'initial': 'up'}, 'initial'),
    ({'u_range': (1.0, -1.0)}, 'u_range'),
    ({'y_range': (0.0, float('nan'))}, 'y_range'),
])
def test_bad_model_arguments_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PreisachModel(uniform(4), **kwargs)


def test_bad_gaussian_and_files_are_rejected(tmp_path):
    with pytest.raises(ValueError, match='positive definite'):
        gaussian(10, (0, 0), [[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match='symmetric'):
        gaussian(10, (0, 0), [[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match='mesh size'):
        uniform(0)
    path = tmp_path / 'w.csv'
    np.savetxt(path, -np.ones((4, 4)), delimiter=',')
    with pytest.raises(ValueError, match='negative'):
        density.load(path)
    with pytest.raises(ValueError, match='.npy/.csv'):
        density.load(tmp_path / 'w.txt')


def test_density_files_load(tmp_path):
    w = density.validate(np.random.default_rng(0).random((6, 6)))
    np.save(tmp_path / 'w.npy', w)
    np.savetxt(tmp_path / 'w.csv', w, delimiter=',')
    assert np.allclose(density.load(tmp_path / 'w.npy'), w)
    assert np.allclose(density.load(tmp_path / 'w.csv'), w)


def test_snapshot_of_other_density_is_rejected():
    state = PreisachModel(uniform(5)).snapshot()
    with pytest.raises(ValueError, match='another mesh, mode or density'):
        PreisachModel(gaussian(5)).restore(state)


def test_paper_mesh_has_80200_hysterons():
    w = uniform(400)
    assert np.count_nonzero(w) == 80200
    assert w.sum() == pytest.approx(1.0)


@pytest.mark.parametrize('mode', ['discrete', 'continuous'])
def test_branch_solver_roots(mode):
    """solve_normalized: x + c Y(x) = d (backward Euler) and Y(x) = r (inverse) on the branch."""
    rng = np.random.default_rng(9)
    model = PreisachModel(gaussian(60, (0.2, -0.2), [[0.15, 0.05], [0.05, 0.15]]), mode=mode)
    checked = collections.Counter()
    for _ in range(300):
        model.step(rng.uniform(-1.1, 1.1))
        before = model.snapshot()
        c, d = 10 ** rng.uniform(-3, 3), rng.uniform(-5, 5)
        x = model.solve_normalized(1.0, c, d)
        assert model.snapshot() == before            # the memory is only read
        target = rng.uniform(-1.0, 1.0)
        x_inv = model.solve_normalized(0.0, 1.0, target)
        y = model.step_normalized(x)
        model.restore(before)
        y_inv = model.step_normalized(x_inv)
        model.restore(before)
        # At a bound of [-1, 1] the root lies beyond it: the left side there is still
        # short of d (at +1) or past it (at -1); likewise the inverse's output.
        if x in (-1.0, 1.0):
            checked['bound'] += 1
            assert (x + c * y <= d + 1e-12) if x == 1.0 else (x + c * y >= d - 1e-12)
        if x_inv in (-1.0, 1.0):
            checked['bound'] += 1
            assert (y_inv <= target + 1e-12) if x_inv == 1.0 else (y_inv >= target - 1e-12)
        if mode == 'continuous':
            if -1.0 < x < 1.0:
                checked['root'] += 1
                assert abs(x + c * y - d) <= 1e-11 * (1 + abs(d))
            if -1.0 < x_inv < 1.0:
                checked['inverse'] += 1
                assert abs(y_inv - target) <= 1e-12
        else:   # a staircase: x + c Y - d changes sign at the root, along the motion
            x0, y0 = before['u'], before['y']
            rising = x0 + c * y0 < d
            near = x - 1e-9 if rising else x + 1e-9
            if (near > x0) if rising else (near < x0):
                checked['before_root'] += 1
                y_near = model.step_normalized(near)
                model.restore(before)
                assert (near + c * y_near < d) == rising
            if -1.0 < x < 1.0:
                checked['root'] += 1
                assert (x + c * y >= d) == rising or x + c * y == d
    # every case was checked one way or the other, and each way often
    assert len(checked) == 3 and min(checked.values()) >= 100, checked
