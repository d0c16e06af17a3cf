"""
Pairing by stamp and loss accounting: the one policy of ``analyze``, ``identify`` and the soak.

A sample's messages share its reference's stamp (:mod:`.contract`): the state
and the command carry it, and the plant simulator stamps its output with the
stamp of the command it answers.  So

* a stream's samples missing from its stamp grid are counted by
  :class:`StampGrid` (the nodes' and the recorder's live loss counts, and the
  holes in a recorded reference);
* an output answers the sample of its stamp (:func:`match`); only when no
  output stamp equals any sample's (a plant that stamps its receive time) does
  the k-th output answer the k-th sample, so a lost output shows as missing
  at the end;
* what is missing is counted, never hidden (:class:`~.run.Losses` of the
  :class:`~.run.Run` that :func:`pair` returns).

Arrays and integers in, arrays and counts out: nothing here reads a file.
"""

from dataclasses import dataclass
import math
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.options import (GRID_COLUMNS, GRID_GAPS, GRID_LAST, GRID_LONGEST, GRID_LOST,
                            GRID_OFF_GRID, GRID_PERIOD, GRID_REGULAR, GRID_STARTED,
                            GRID_TOLERANCE)
from .run import Losses, Run

__all__ = ['StampGrid', 'reference_period_ns', 'Match', 'match', 'Sample', 'pair']


class StampGrid:
    """
    Samples missing from a stream whose stamps lie on a regular grid.

    Parameters
    ----------
    period_ns : int
        Expected period (ns); 0 learns it as the median of the first
        :data:`LEARN` steps of at most ``timeout_ns`` (the samples missing
        meanwhile are counted once it is known).
    timeout_ns : float
        A longer step is a pause of the stream (a gap), not a loss -- unless
        the sample after it arrives more than ``timeout_ns`` late: then it
        waited in this node's queue, which dropped the samples between (a
        keep-last queue overflowing while the node was stalled).

    Notes
    -----
    A stamp says samples are missing only on the grid: a step ``d`` of more than
    1.5 periods P misses ``k - 1`` samples (``k = round(d / P)``, less the
    ``between`` samples that came in meanwhile but were rejected: counted there,
    not lost) when ``d`` is within :data:`~preisach_ff.core.options.GRID_TOLERANCE`
    of ``k P`` and the :data:`REGULAR` steps before it were on the grid too (a
    stream is presumed on it from the start).  Any other long step -- stamps taken
    from a clock at irregular times, e.g. ``ros2 topic pub`` with ``stamp: now`` --
    counts in :attr:`off_grid`, not as lost: such stamps cannot say whether a
    sample is missing.  Stamps not after the last one are ignored.  ``lost`` is the
    total, ``longest`` the longest run of consecutive missing samples, ``gaps`` the
    pauses; :attr:`event` names what the last step was (``'lost'``, ``'gap'``,
    ``'off_grid'`` or None), so that a log line names what the counters count.
    Feed it the accepted samples only: a rejected one (a NaN stamped 0) neither
    moves the grid nor makes a gap.

    """

    LEARN = 16
    #: Steps on the grid in a row before a long step on it counts samples as lost.
    REGULAR = 16

    def __init__(self, period_ns: int = 0, timeout_ns: float = math.inf) -> None:
        #: The counters as int64 columns ``GRID_*`` (:mod:`preisach_ff.core.options`),
        #: which compiled message kernels update in place.
        self.state = np.zeros(GRID_COLUMNS, dtype=np.int64)
        self.state[GRID_PERIOD] = int(period_ns)
        self.state[GRID_REGULAR] = self.REGULAR
        self.timeout_ns = timeout_ns
        #: What the last step was: ``'lost'``, ``'gap'``, ``'off_grid'``, None (none of them).
        self.event: str | None = None
        self._learning: list[tuple[int, int]] = []

    @property
    def period_ns(self) -> int | None:
        """Return the period (ns), None while it is learned."""
        return int(self.state[GRID_PERIOD]) or None

    @period_ns.setter
    def period_ns(self, value: int | None) -> None:
        self.state[GRID_PERIOD] = value or 0

    @property
    def last_ns(self) -> int | None:
        """Return the last stamp taken (ns), None before the first."""
        return int(self.state[GRID_LAST]) if self.state[GRID_STARTED] else None

    @last_ns.setter
    def last_ns(self, value: int | None) -> None:
        self.state[GRID_STARTED] = value is not None
        self.state[GRID_LAST] = value or 0

    @property
    def lost(self) -> int:
        """Return the samples missing so far."""
        return int(self.state[GRID_LOST])

    @property
    def longest(self) -> int:
        """Return the longest run of consecutive missing samples."""
        return int(self.state[GRID_LONGEST])

    @property
    def gaps(self) -> int:
        """Return the number of pauses of the stream."""
        return int(self.state[GRID_GAPS])

    @property
    def off_grid(self) -> int:
        """Return the long steps off the grid (samples may be missing there, not counted)."""
        return int(self.state[GRID_OFF_GRID])

    def observe(self, stamp_ns: int, late_ns: float = 0, between: int = 0) -> int:
        """
        Take the next stamp (ns), received ``late_ns`` after it; return the samples missing.

        ``between``: samples since the last stamp that were received and
        rejected (not missing).  A pause (see the class notes) counts in
        :attr:`gaps` and misses none.
        """
        last = self.last_ns
        if last is not None and stamp_ns <= last:
            return 0
        self.last_ns = stamp_ns
        self.event = None
        if last is None:
            return 0
        step = stamp_ns - last
        if step > self.timeout_ns and late_ns <= self.timeout_ns:
            self.state[GRID_GAPS] += 1
            self.event = 'gap'
            return 0
        if self.period_ns is not None:
            return self._count(step, between)
        self._learning.append((step, between))
        short = [d for d, _ in self._learning if d <= self.timeout_ns]
        if len(short) < self.LEARN:
            return 0
        steps, self._learning = self._learning, []
        self.period_ns = int(np.median(short))
        return sum(self._count(d, b) for d, b in steps)

    def _count(self, step, between=0):
        period, state = self.period_ns, self.state
        k = int(round(step / period))
        on_grid = k >= 1 and abs(step - k * period) <= GRID_TOLERANCE * period
        regular = state[GRID_REGULAR] >= self.REGULAR
        state[GRID_REGULAR] = state[GRID_REGULAR] + 1 if on_grid else 0
        if step <= 1.5 * period:
            return 0
        if not (on_grid and regular):
            state[GRID_OFF_GRID] += 1
            self.event = 'off_grid'
            return 0
        missing = max(k - 1 - between, 0)
        if not missing:
            return 0
        state[GRID_LOST] += missing
        state[GRID_LONGEST] = max(self.longest, missing)
        self.event = 'lost'
        return missing


def reference_period_ns(stamps: ArrayLike) -> int | None:
    """Return the median step of increasing reference stamps (ns), or None below two."""
    steps = np.diff(np.asarray(stamps, dtype=np.int64))
    steps = steps[steps > 0]
    return int(np.median(steps)) if steps.size else None


@dataclass(frozen=True)
class Match:
    """
    Which output answers which sample (:func:`match`).

    ``samples[k]`` and ``outputs[k]`` are the indices of the k-th pair;
    ``by`` is ``'stamp'`` or ``'order'``.
    """

    samples: NDArray[np.int64]
    outputs: NDArray[np.int64]
    by: str

    @property
    def order_paired(self) -> int:
        """Return the number of pairs made by order (0 when paired by stamp)."""
        return len(self.samples) if self.by == 'order' else 0


def match(stamps: Sequence[int | None], output_stamps: Sequence[int | None]) -> Match:
    """
    Pair samples with the outputs that answer them: the one pairing policy.

    ``stamps`` are the samples' stamps (integer ns) in order, ``output_stamps``
    those of the outputs in receive order; None is no stamp and matches nothing.
    A sample takes the first output of its stamp.  When no output stamp equals
    any sample's (a plant that stamps its receive time), the k-th output
    answers the k-th sample (as many pairs as the shorter of the two has).
    """
    first: dict[int, int] = {}
    for j, stamp in enumerate(output_stamps):
        if stamp is not None:
            first.setdefault(stamp, j)
    found = [(i, first[stamp]) for i, stamp in enumerate(stamps)
             if stamp is not None and stamp in first]
    if found:
        i, j = (np.array(column, dtype=np.int64) for column in zip(*found))
        return Match(i, j, 'stamp')
    order = np.arange(min(len(stamps), len(output_stamps)), dtype=np.int64)
    return Match(order, order, 'order')


#: One message of a run as :func:`pair` takes it: ``(stamp_ns, names, positions)``.
Sample = tuple[int, Sequence[str], Sequence[float]]


def pair(refs: Iterable[Sample], states: Iterable[Sample], outputs: Iterable[Sample],
         channels: Sequence[str], gap_ns: float | None = None) -> Run:
    """
    Pair the messages of a closed-loop run; return its :class:`~.run.Run`.

    ``refs``, ``states`` and ``outputs`` are ``(stamp_ns, names, positions)`` of
    the reference, the compensator state and the plant output in receive order
    (the references are taken in stamp order).  A reference pairs with the state
    of its stamp, that state with its output by :func:`match`.  A stamp step
    longer than ``gap_ns`` (default: never) is a pause of the reference, not a
    loss.  The run holds the complete samples (``t`` from the first one's
    stamp, ``stamp0_ns``) and what is missing (:class:`~.run.Losses`).  Raises
    ValueError when a message lacks a channel.
    """
    refs = sorted(refs, key=lambda ref: ref[0])      # the grid is in stamp order
    states = {stamp: dict(zip(names, pos)) for stamp, names, pos in states}
    outputs = [(stamp, dict(zip(names, pos))) for stamp, names, pos in outputs]
    answered = [stamp for stamp, _, _ in refs if stamp in states]
    found = match(answered, [stamp for stamp, _ in outputs])
    output_of = {answered[i]: outputs[j][1] for i, j in zip(found.samples, found.outputs)}
    grid = StampGrid(reference_period_ns([stamp for stamp, _, _ in refs]) or 0,
                     math.inf if gap_ns is None else gap_ns)
    losses = Losses(references=len(refs), order_paired=found.order_paired)
    rows, run = [], 0
    for stamp, names, pos in refs:
        lost = grid.observe(stamp)
        if lost:
            losses.missing_references += lost
            run += lost
            losses.longest_miss_run = max(losses.longest_miss_run, run)
        state, out = states.get(stamp), output_of.get(stamp)
        if state is None:
            losses.missing_commands += 1
        elif out is None:
            losses.missing_outputs += 1
        else:
            rows.append((stamp, dict(zip(names, pos)), state, out))
            run = 0
            continue
        run += 1
        losses.longest_miss_run = max(losses.longest_miss_run, run)
    shape = (len(rows), len(channels))
    r, u, y_model, y = (np.empty(shape) for _ in range(4))
    for row, (stamp, ref, state, out) in enumerate(rows):
        try:
            for j, name in enumerate(channels):
                r[row, j] = ref[name]
                u[row, j] = state[f'{name}/command']
                y_model[row, j] = state[f'{name}/model_output']
                y[row, j] = out[name]
        except KeyError as err:
            raise ValueError(f'the sample stamped {stamp} ns has no value {err} (channels '
                             f'{list(channels)}; state {list(state)}; output {list(out)})'
                             ) from None
    stamps = np.array([row[0] for row in rows], dtype=np.int64)
    stamp0 = int(stamps[0]) if len(stamps) else 0
    return Run(list(channels), (stamps - stamp0) * 1e-9, r, u, y_model, y, losses=losses,
               stamp0_ns=stamp0)
