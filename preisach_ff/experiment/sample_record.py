"""
The samples the online identifier keeps: decimated, with the path's memory (ROS-free).

:class:`SampleRecord` keeps every ``decimation``-th sample of the followed
channels' commands ``u`` and outputs ``y`` and, before each kept one, two rows
without an output (``y`` NaN, the kept sample's ``t``): each channel's least and
greatest command since the kept sample before (itself included), in the order
they came.  A Preisach model's output depends on the path's reversal points
(its memory), which a decimated path misses: on config/deformable_mirror.yaml
(every 23rd sample kept) the running model -- the plant's own -- mispredicted
its own outputs by 2.5e-2 to 4.7e-2 once the chirp passed 2 Hz, from the memory
walked on the kept samples alone.  With the extremes the memory is exact while a
channel reverses at most twice between two kept samples (at 43 Hz kept: a
reference below some 20 Hz).

The rows are appended into buffers that grow by doubling (dropped rows are
reclaimed then).  Appended by concatenation, the whole record was copied at
every batch: 120 s of the mirror's 468 channels in 0.2 s batches took 0.053 of
a core of the identifier's callbacks, in these buffers 0.006.
"""

from typing import Any

import numpy as np

__all__ = ['SampleRecord']


class SampleRecord:
    """
    The kept rows: ``t`` (k,) and ``u``, ``y`` (k, channels), appended, dropped in front.

    Parameters
    ----------
    width : int
        The number of channels.
    decimation : int
        Every this many samples one is kept (1: all, and no rows without an output).

    """

    def __init__(self, width: int, decimation: int) -> None:
        self.decimation = int(decimation)
        self._t: np.ndarray = np.empty(0)
        self._u: np.ndarray = np.empty((0, width))
        self._y: np.ndarray = np.empty((0, width))
        self._lo = self._hi = 0
        self._seen = 0
        self._pending: np.ndarray = np.empty((0, width))

    @property
    def t(self) -> np.ndarray:
        """Return the kept rows' times."""
        return self._t[self._lo:self._hi]

    @property
    def u(self) -> np.ndarray:
        """Return the kept rows' commands."""
        return self._u[self._lo:self._hi]

    @property
    def y(self) -> np.ndarray:
        """Return the kept rows' outputs (NaN: a point of the path only)."""
        return self._y[self._lo:self._hi]

    def add(self, t: Any, u: Any, y: Any) -> int:
        """
        Take samples (time order; one with a non-finite value is dropped); return rows kept.

        Every ``decimation``-th sample counts from the first ever taken, whatever
        the batches.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        u = np.asarray(u, dtype=float).reshape(len(t), -1)
        y = np.asarray(y, dtype=float).reshape(len(t), -1)
        keep = (np.arange(self._seen, self._seen + len(t)) % self.decimation) == 0
        self._seen += len(t)
        ok = np.isfinite(t) & np.all(np.isfinite(u), axis=1) & np.all(np.isfinite(y), axis=1)
        keep &= ok
        if self.decimation > 1:
            t, u, y = self._between(t[ok], u[ok], y[ok], keep[ok])
        else:
            t, u, y = t[keep], u[keep], y[keep]
        if len(t):
            self._append(t, u, y)
        return len(t)

    def drop(self, first: int) -> None:
        """Drop the ``first`` rows."""
        self._lo = min(self._hi, self._lo + first)

    def _between(self, t, u, y, keep):
        """Return the kept samples of finite ones, each after its path's two extremes."""
        rows = np.concatenate([self._pending, u])
        at = len(self._pending) + np.flatnonzero(keep)
        if not len(at):
            self._pending = rows
            return t[:0], u[:0], y[:0]
        starts = np.r_[0, at[:-1] + 1]
        out_u = np.empty((3 * len(at), u.shape[1]))
        cols = np.arange(u.shape[1])
        for i, (a, b) in enumerate(zip(starts, at + 1)):
            seg = rows[a:b]
            lo, hi = seg.argmin(axis=0), seg.argmax(axis=0)
            first = np.where(lo <= hi, seg[lo, cols], seg[hi, cols])
            second = np.where(lo <= hi, seg[hi, cols], seg[lo, cols])
            out_u[3 * i:3 * i + 3] = first, second, rows[b - 1]
        self._pending = rows[at[-1] + 1:]
        out_y = np.full_like(out_u, np.nan)
        out_y[2::3] = y[keep]
        return np.repeat(t[keep], 3), out_u, out_y

    def _append(self, t, u, y):
        n, live = len(t), self._hi - self._lo
        if self._hi + n > len(self._t):
            size = max(1024, 2 * (live + n))
            grown = [np.empty((size,) + a.shape[1:]) for a in (self._t, self._u, self._y)]
            for new, old in zip(grown, (self._t, self._u, self._y)):
                new[:live] = old[self._lo:self._hi]
            self._t, self._u, self._y = grown
            self._lo, self._hi = 0, live
        self._t[self._hi:self._hi + n] = t
        self._u[self._hi:self._hi + n] = u
        self._y[self._hi:self._hi + n] = y
        self._hi += n
