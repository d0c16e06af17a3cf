"""
Reference signals r(t) of the paper's evaluation (section V) and a few more.

Each signal is a callable ``r = signal(t)`` on scalars or numpy arrays.  The two
signals of the paper are pinned: the zigzag of growing amplitude (Fig. 7) and the
0.9-amplitude linear chirp from 0.1 to 10 Hz (Fig. 8).  Two more excite an
actuator for identification (:mod:`.identification`): first-order reversal
curves (:class:`Forc`) and alternating extrema of decaying random amplitude
(:class:`Excitation`).
"""

import math
import os
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['Zigzag', 'Chirp', 'Sine', 'Constant', 'CsvPlayback', 'Ramps', 'Forc', 'Excitation',
           'KINDS', 'make']

#: The type of every signal here: ``r = signal(t)``.
Signal = Callable[[ArrayLike], NDArray[np.floating]]


class Zigzag:
    """
    Triangle wave starting at 0 and rising, amplitude growing linearly (Fig. 7).

    ``periods`` periods over ``duration`` seconds; the amplitude grows from
    ``amplitude_start`` at ``t = 0`` to ``amplitude_end`` at ``t = duration``.
    """

    def __init__(self, duration: float = 10.0, periods: float = 10,
                 amplitude_start: float = 0.1, amplitude_end: float = 1.0) -> None:
        self.duration, self.periods = float(duration), float(periods)
        self.amplitude_start, self.amplitude_end = float(amplitude_start), float(amplitude_end)

    def __call__(self, t: ArrayLike) -> NDArray[np.floating]:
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

    def __init__(self, amplitude: float = 0.9, f0: float = 0.1, f1: float = 10.0,
                 duration: float = 10.0, offset: float = 0.0) -> None:
        self.amplitude, self.f0, self.f1 = float(amplitude), float(f0), float(f1)
        self.duration, self.offset = float(duration), float(offset)

    def frequency(self, t: ArrayLike) -> NDArray[np.floating]:
        """Instantaneous frequency in Hz at time ``t``."""
        return self.f0 + (self.f1 - self.f0) * np.asarray(t, dtype=float) / self.duration

    def __call__(self, t: ArrayLike) -> NDArray[np.floating]:
        t = np.asarray(t, dtype=float)
        phase = self.f0 * t + (self.f1 - self.f0) * t * t / (2.0 * self.duration)
        return self.offset + self.amplitude * np.sin(2.0 * math.pi * phase)


class Sine:
    """Harmonic ``r = offset + A sin(2 pi f t + phase)``."""

    def __init__(self, amplitude: float = 0.9, frequency: float = 1.0, offset: float = 0.0,
                 phase: float = 0.0) -> None:
        self.amplitude, self.freq = float(amplitude), float(frequency)
        self.offset, self.phase = float(offset), float(phase)

    def __call__(self, t: ArrayLike) -> NDArray[np.floating]:
        t = np.asarray(t, dtype=float)
        return self.offset + self.amplitude * np.sin(2.0 * math.pi * self.freq * t + self.phase)


class Constant:
    """Constant reference ``r = value``."""

    def __init__(self, value: float = 0.0) -> None:
        self.value = float(value)

    def __call__(self, t: ArrayLike) -> NDArray[np.floating]:
        return np.full_like(np.asarray(t, dtype=float), self.value)


class CsvPlayback:
    """
    Play back a CSV of ``t, r`` rows, linear between rows and held outside them.

    One value column drives every channel.  A header row ``t,<channel>,...``
    gives each channel a column of its own, named by the header in any order
    (``t,r``: one column for every channel again); with ``channels`` (the
    generator's, in their order) the header must name exactly those, and the
    signal returns one value per channel, shape ``t.shape + (channels,)``, in
    that order.  :attr:`channels` is that order, or None for one column.
    Lines starting with ``#`` are comments.  Raises ``ValueError`` naming the
    file, the row or column and the reason: no header for several columns, a
    header naming channels that are not ``channels`` or missing one of them,
    rows whose cell count is not the header's, non-numeric or NaN/Inf cells,
    ``t`` not increasing.
    """

    def __init__(self, path: str | os.PathLike[str],
                 channels: list[str] | tuple[str, ...] | None = None) -> None:
        self.path = str(path)
        where = f'reference CSV {self.path!r}'
        header, skip = _csv_header(self.path, where)
        try:
            data = np.loadtxt(path, delimiter=',', ndmin=2, comments='#', skiprows=skip)
        except (OSError, ValueError) as err:
            raise ValueError(f'cannot read {where}: {err}') from None
        width = 2 if header is None else len(header) + 1
        if data.shape[0] < 1 or data.shape[1] < 2:
            raise ValueError(f'{where} needs rows of "t, r"')
        if data.shape[1] != width:
            raise ValueError(f'{where}: {data.shape[1]} columns but no header row naming '
                             'the channels (t,<channel>,...)' if header is None else
                             f'{where}: the header has {width} columns, the rows '
                             f'{data.shape[1]}')
        bad = np.argwhere(~np.isfinite(data))
        if len(bad):
            row, col = bad[0]
            name = 't' if col == 0 else ('r' if header is None else header[col - 1])
            raise ValueError(f'{where}: data row {row + 1}, column {name}: '
                             f'{data[row, col]} (the values must be finite)')
        t = data[:, 0]
        if not np.all(np.diff(t) > 0):
            raise ValueError(f'{where} needs increasing t')
        self.times, self.channels = t, None
        if header is None or header == ['r']:
            self.values = data[:, 1]
            return
        names = list(header) if channels is None else list(channels)
        unknown = [c for c in header if c not in names]
        missing = [c for c in names if c not in header]
        if unknown or missing:
            raise ValueError(
                f'{where}: the header ' + (f'names {", ".join(unknown)}, not a channel'
                                           if unknown else f'has no column {missing[0]}')
                + f' (channels: {", ".join(names)}; one column for all: t,r)')
        self.channels = names
        self.values = data[:, [1 + header.index(c) for c in names]]

    def __call__(self, t: ArrayLike) -> NDArray[np.floating]:
        t = np.asarray(t, dtype=float)
        if self.values.ndim == 1:
            return np.interp(t, self.times, self.values)
        return np.stack([np.interp(t, self.times, v) for v in self.values.T], axis=-1)


def _csv_header(path: str, where: str) -> tuple[list[str] | None, int]:
    """
    Return the header's value-column names (None: no header) and the lines before the data.

    A header is the first line that is no comment, if its first cell is not a
    number; it must be ``t,<name>,...`` with distinct non-empty names.
    """
    try:
        with open(path, encoding='utf-8') as f:
            for number, line in enumerate(f, start=1):
                if line.strip() and not line.lstrip().startswith('#'):
                    break
            else:
                return None, 0
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f'cannot read {where}: {err}') from None
    cells = [c.strip() for c in line.split(',')]
    try:
        float(cells[0])
        return None, 0
    except ValueError:
        pass
    if cells[0] != 't' or len(cells) < 2:
        raise ValueError(f'{where}: line {number}: a header row is t,<channel>,... (or t,r), '
                         f'got {line.strip()!r}')
    names = cells[1:]
    if not all(names) or len(set(names)) != len(names):
        raise ValueError(f'{where}: line {number}: the header needs distinct channel names, '
                         f'got {line.strip()!r}')
    return names, number


class Ramps:
    """
    Straight ramps through ``levels`` at one speed, starting at ``t = 0``, then held.

    ``levels`` are the turning points (the first is the value at ``t = 0``);
    ``ramp_rate`` is the speed in units per second.  :attr:`duration` is the
    time the last level is reached.
    """

    def __init__(self, levels: ArrayLike, ramp_rate: float) -> None:
        levels = np.asarray(levels, dtype=float)
        rate = float(ramp_rate)
        if levels.ndim != 1 or len(levels) < 1 or not np.all(np.isfinite(levels)):
            raise ValueError('ramp levels must be a non-empty list of finite numbers')
        if not (math.isfinite(rate) and rate > 0.0):
            raise ValueError(f'ramp_rate must be a positive number, got {ramp_rate!r}')
        keep = np.r_[True, np.diff(levels) != 0.0]
        self.levels, self.ramp_rate = levels[keep], rate
        self.times = np.r_[0.0, np.cumsum(np.abs(np.diff(self.levels)))] / rate
        self.duration = float(self.times[-1])

    @staticmethod
    def path_length(levels: ArrayLike) -> float:
        """Return the distance travelled through ``levels``."""
        return float(np.sum(np.abs(np.diff(np.asarray(levels, dtype=float)))))

    def __call__(self, t: ArrayLike) -> NDArray[np.floating]:
        return np.interp(np.asarray(t, dtype=float), self.times, self.levels)


class Forc(Ramps):
    """
    First-order reversal curves (FORCs): the measurement that excites every cell.

    From 0 the input ramps to positive and then to negative saturation
    (``offset -+ amplitude``), which wipes out any earlier memory.  For each of
    ``levels`` levels ``alpha_k = -1 + 2 k / levels`` (k = 1 .. levels, normalized)
    it rises from negative saturation to ``alpha_k`` and falls to each
    ``beta_kj = alpha_k - 2 j / levels`` in turn (j = 1 .. k), **returning to
    alpha_k in between** (the return wipes out the reversal, so each fall starts
    from the same memory); the last fall of a level ends at negative saturation,
    where the next level starts.  The run ends with a ramp back to 0.  The
    reversal points lie on the grid of ``levels`` cells, so an identification
    mesh ``M = levels`` has a reversal corner in every cell.  Ramps run at
    ``ramp_rate`` (units per second) or, if ``ramp_rate`` is 0, at the speed that
    fills ``duration``.
    """

    def __init__(self, levels: int = 20, amplitude: float = 1.0, offset: float = 0.0,
                 ramp_rate: float = 0.0, duration: float = 60.0) -> None:
        levels = int(levels)
        if levels < 1:
            raise ValueError(f'forc_levels must be >= 1, got {levels}')
        grid = -1.0 + 2.0 * np.arange(levels + 1) / levels
        path = [0.0, 1.0, -1.0]
        for k in range(1, levels + 1):
            for j in range(1, k + 1):
                path += [grid[k], grid[k - j]]
        path.append(0.0)
        points = float(offset) + float(amplitude) * np.array(path)
        super().__init__(points, ramp_rate or self.path_length(points) / float(duration))
        self.forc_levels = levels


class Excitation(Ramps):
    """
    Alternating extrema of decaying, randomly varied amplitude, ending at 0.

    The first four extrema alternate between ``offset + amplitude`` and
    ``offset - amplitude`` (the first two wipe out any earlier memory, the next two
    switch every cell of the plane once more after that); extremum ``k`` of ``extrema`` has the
    amplitude ``amplitude * (1 - k / extrema) * U_k`` with ``U_k`` uniform in
    ``[0.2, 1]`` (``numpy.random.default_rng(seed)``), alternating in sign.  Shorter
    than :class:`Forc` for the same coverage of the plane's large loops, it
    covers the plane less evenly.  Ramps run at ``ramp_rate`` or fill ``duration``.
    """

    def __init__(self, extrema: int = 40, amplitude: float = 1.0, offset: float = 0.0,
                 seed: int = 0, ramp_rate: float = 0.0, duration: float = 20.0) -> None:
        extrema = int(extrema)
        if extrema < 4:
            raise ValueError(f'excitation_extrema must be >= 4, got {extrema}')
        rng = np.random.default_rng(int(seed))
        k = np.arange(extrema)
        size = (1.0 - k / extrema) * rng.uniform(0.2, 1.0, extrema)
        size[:4] = 1.0
        peaks = np.where(k % 2 == 0, 1.0, -1.0) * size
        points = float(offset) + float(amplitude) * np.r_[0.0, peaks, 0.0]
        super().__init__(points, ramp_rate or self.path_length(points) / float(duration))
        self.extrema, self.seed = extrema, int(seed)


KINDS = {'zigzag': Zigzag, 'chirp': Chirp, 'sine': Sine, 'constant': Constant,
         'csv': CsvPlayback, 'forc': Forc, 'excitation': Excitation}


def make(kind: str, **params: Any) -> Signal:
    """Build a signal by kind name (one of :data:`KINDS`)."""
    try:
        cls = KINDS[kind]
    except KeyError:
        raise ValueError(f'signal must be one of {sorted(KINDS)}, got {kind!r}') from None
    return cls(**params)
