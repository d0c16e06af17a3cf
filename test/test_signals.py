"""Tests of the pinned reference signals of section V."""

import math

import numpy as np
from preisach_ff.core import signals
import pytest


def test_chirp_is_the_standard_linear_chirp():
    chirp = signals.Chirp()
    t = np.linspace(0.0, 10.0, 100001)
    r = chirp(t)
    assert np.max(np.abs(r)) == pytest.approx(0.9, abs=1e-6)
    phase = 0.1 * t + 9.9 * t * t / 20.0
    assert np.allclose(r, 0.9 * np.sin(2 * math.pi * phase))
    assert chirp.frequency(0.0) == pytest.approx(0.1)
    assert chirp.frequency(10.0) == pytest.approx(10.0)
    # the instantaneous frequency is the phase derivative
    dphase = np.gradient(phase, t)
    assert np.allclose(dphase[1:-1], chirp.frequency(t[1:-1]), atol=1e-6)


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
