"""Tests of the pinned reference signals of section V."""


import numpy as np
from preisach_ff.core import signals
import pytest


def test_chirp_is_the_standard_linear_chirp():
    """
    Fig. 8's chirp, measured: amplitude 0.9, starting at 0 rising, 0.1 to 10 Hz in 10 s.

    Between two zero crossings the phase advances by half a cycle, so ``1 / (2 dt)``
    is the mean frequency over the interval, which for a linear sweep is the
    frequency at its midpoint: ``0.1 + 0.99 t``.
    """
    chirp = signals.Chirp()
    t = np.linspace(0.0, 10.0, 1000001)
    r = chirp(t)
    assert r[0] == 0.0 and r[1] > 0.0
    assert np.max(np.abs(r)) == pytest.approx(0.9, abs=1e-6)
    k = np.flatnonzero(np.sign(r[1:-1]) != np.sign(r[2:])) + 1      # r[k], r[k + 1] differ
    crossings = t[k] - r[k] * (t[k + 1] - t[k]) / (r[k + 1] - r[k])
    assert len(crossings) == 100            # 50.5 cycles in 10 s: the 101st crossing is t = 10
    mid = 0.5 * (crossings[1:] + crossings[:-1])
    measured = 0.5 / np.diff(crossings)
    assert np.max(np.abs(measured - (0.1 + 0.99 * mid))) < 1e-4
    assert chirp.frequency(0.0) == pytest.approx(0.1)
    assert chirp.frequency(10.0) == pytest.approx(10.0)
    assert np.allclose(chirp.frequency(mid), 0.1 + 0.99 * mid, rtol=0, atol=1e-12)


def test_zigzag_starts_at_zero_rising_with_growing_amplitude():
    zig = signals.Zigzag()
    t = np.linspace(0.0, 10.0, 40001)
    r = zig(t)
    assert r[0] == 0.0 and r[1] > 0.0
    peaks = t[1:-1][(r[1:-1] > r[:-2]) & (r[1:-1] >= r[2:])]
    assert len(peaks) == 10
    assert np.allclose(np.diff(peaks), 1.0, atol=1e-3)
    assert zig(0.25) == pytest.approx(0.1 + 0.9 * 0.025)
    assert zig(9.75) == pytest.approx(-(0.1 + 0.9 * 0.975))
    assert np.max(np.abs(np.diff(r))) < 4 * 1.0 * 2.5e-4 * 1.01   # piecewise linear, 4 A / T


def test_sine_constant_and_csv(tmp_path):
    assert signals.Sine(0.5, 2.0)(0.125) == pytest.approx(0.5)
    assert np.all(signals.Constant(0.3)(np.arange(5)) == 0.3)
    path = tmp_path / 'r.csv'
    path.write_text('# t, r\n0.0, 0.0\n1.0, 1.0\n2.0, 0.0\n')
    play = signals.CsvPlayback(path)
    assert play(0.5) == pytest.approx(0.5) and play(5.0) == 0.0
    path.write_text('0.0, 0.0\n0.0, 1.0\n')
    with pytest.raises(ValueError, match='increasing'):
        signals.CsvPlayback(path)
    with pytest.raises(ValueError, match='one of'):
        signals.make('square')


def _turns(r):
    d = np.diff(r)
    d = d[d != 0]
    idx = np.flatnonzero(np.diff(r))
    return r[idx[1:][np.sign(d[1:]) != np.sign(d[:-1])]]


def test_forc_visits_every_reversal_corner_of_its_grid():
    forc = signals.Forc(levels=4, amplitude=2.0, offset=1.0, ramp_rate=8.0)
    levels = 1.0 + 2.0 * np.array([0.0, 1.0, -1.0, -0.5, -1.0, 0.0, -0.5, 0.0, -1.0])
    assert np.allclose(forc.levels[:len(levels)], levels)
    assert forc(0.0) == 1.0 and forc(forc.duration) == 1.0 and forc(forc.duration + 5) == 1.0
    # every (alpha_k, beta_kj) pair of the grid is a (max, following min) pair
    grid = -1.0 + 2.0 * np.arange(5) / 4
    turns = (forc.levels[1:-1] - 1.0) / 2.0
    pairs = {(round(a, 9), round(b, 9)) for a, b in zip(turns[:-1], turns[1:]) if a > b}
    assert {(round(grid[k], 9), round(grid[k - j], 9)) for k in range(1, 5)
            for j in range(1, k + 1)} <= pairs
    # constant ramp speed
    t = np.linspace(0.0, forc.duration, 20001)
    assert np.max(np.abs(np.diff(forc(t)))) <= 8.0 * (t[1] - t[0]) * (1 + 1e-9)
    assert signals.Forc(levels=4, duration=10.0).duration == pytest.approx(10.0)


def test_excitation_alternates_decays_and_is_seeded():
    exc = signals.Excitation(extrema=30, amplitude=0.5, offset=0.1, seed=3, duration=5.0)
    again = signals.Excitation(extrema=30, amplitude=0.5, offset=0.1, seed=3, duration=5.0)
    other = signals.Excitation(extrema=30, amplitude=0.5, offset=0.1, seed=4, duration=5.0)
    assert np.array_equal(exc.levels, again.levels)
    assert not np.array_equal(exc.levels, other.levels)
    peaks = exc.levels[1:-1] - 0.1
    assert np.allclose(peaks[:4], [0.5, -0.5, 0.5, -0.5])
    assert np.all(np.sign(peaks[1:]) == -np.sign(peaks[:-1]))
    assert np.all(np.abs(peaks[4:]) <= 0.5 * (1 - np.arange(4, 30) / 30) + 1e-12)
    assert exc(0.0) == pytest.approx(0.1) and exc(exc.duration) == pytest.approx(0.1)
    assert exc.duration == pytest.approx(5.0)
    with pytest.raises(ValueError, match='excitation_extrema'):
        signals.Excitation(extrema=3)
