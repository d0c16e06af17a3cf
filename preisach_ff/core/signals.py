"""
Reference signals r(t) of the paper's evaluation (section V) and a few more.

Each signal is a callable ``r = signal(t)`` on scalars or numpy arrays.  The two
signals of the paper are pinned: the zigzag of growing amplitude (Fig. 7) and the
0.9-amplitude linear chirp from 0.1 to 10 Hz (Fig. 8).
"""

import math

import numpy as np

__all__ = ['Zigzag', 'Chirp', 'Sine', 'Constant', 'CsvPlayback', 'KINDS', 'make']


class Zigzag:
    """
    Triangle wave starting at 0 and rising, amplitude growing linearly (Fig. 7).

    ``periods`` periods over ``duration`` seconds; the amplitude grows from
    ``amplitude_start`` at ``t = 0`` to ``amplitude_end`` at ``t = duration``.
    """

    def __init__(self, duration=10.0, periods=10, amplitude_start=0.1, amplitude_end=1.0):
        self.duration, self.periods = float(duration), float(periods)
        self.amplitude_start, self.amplitude_end = float(amplitude_start), float(amplitude_end)

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        phase = np.mod(t * self.periods / self.duration + 0.25, 1.0)
        growth = self.amplitude_start + (self.amplitude_end - self.amplitude_start) * (
            t / self.duration)
        return growth * (1.0 - 4.0 * np.abs(phase - 0.5))


class Chirp:
    """
    Linear chirp ``r = A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)))`` (Fig. 8).

    The instantaneous frequency ``f0 + (f1 - f0) t / T`` runs from ``f0`` to ``f1``
    over ``T = duration``; the paper's values are A = 0.9, f0 = 0.1 Hz, f1 = 10 Hz,
    T = 10 s.
    """

    def __init__(self, amplitude=0.9, f0=0.1, f1=10.0, duration=10.0, offset=0.0):
        self.amplitude, self.f0, self.f1 = float(amplitude), float(f0), float(f1)
        self.duration, self.offset = float(duration), float(offset)

    def frequency(self, t):
        """Instantaneous frequency in Hz at time ``t``."""
        return self.f0 + (self.f1 - self.f0) * np.asarray(t, dtype=float) / self.duration

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        phase = self.f0 * t + (self.f1 - self.f0) * t * t / (2.0 * self.duration)
        return self.offset + self.amplitude * np.sin(2.0 * math.pi * phase)


class Sine:
    """Harmonic ``r = offset + A sin(2 pi f t + phase)``."""

    def __init__(self, amplitude=0.9, frequency=1.0, offset=0.0, phase=0.0):
        self.amplitude, self.freq = float(amplitude), float(frequency)
        self.offset, self.phase = float(offset), float(phase)

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        return self.offset + self.amplitude * np.sin(2.0 * math.pi * self.freq * t + self.phase)


class Constant:
    """Constant reference ``r = value``."""

    def __init__(self, value=0.0):
        self.value = float(value)

    def __call__(self, t):
        return np.full_like(np.asarray(t, dtype=float), self.value)


class CsvPlayback:
    """Play back a CSV of ``t, r`` rows, linear between rows and held outside them."""

    def __init__(self, path):
        try:
            data = np.loadtxt(path, delimiter=',', ndmin=2, comments='#')
        except (OSError, ValueError) as err:
            raise ValueError(f'cannot read reference CSV {path!r}: {err}') from None
        if data.shape[1] < 2 or data.shape[0] < 1:
            raise ValueError(f'reference CSV {path!r} needs rows of "t, r"')
        t, r = data[:, 0], data[:, 1]
        if not (np.all(np.isfinite(data[:, :2])) and np.all(np.diff(t) > 0)):
            raise ValueError(f'reference CSV {path!r} needs finite values and increasing t')
        self.path, self.times, self.values = str(path), t, r

    def __call__(self, t):
        return np.interp(np.asarray(t, dtype=float), self.times, self.values)


KINDS = {'zigzag': Zigzag, 'chirp': Chirp, 'sine': Sine, 'constant': Constant,
         'csv': CsvPlayback}


def make(kind, **params):
    """Build a signal by kind name (``zigzag``, ``chirp``, ``sine``, ``constant``, ``csv``)."""
    try:
        cls = KINDS[kind]
    except KeyError:
        raise ValueError(f'signal must be one of {sorted(KINDS)}, got {kind!r}') from None
    return cls(**params)
