"""
The online identifier: keeps every channel's model current from the loop's commands and outputs.

:class:`OnlineIdentifier` follows the compensator's channels (parameter
``channels``; empty: all), each with its own recursive estimate
(:class:`~preisach_ff.core.identification.recursive.RecursiveEstimate`: the
exponentially weighted normal equations of every sample, ``forgetting_time``
s, the running model as the anchor of what the data do not say).  A channel's
refit (:meth:`OnlineIdentifier.refit`, due every ``period`` s of samples)

1. solves its estimate -- the samples folded so far, i.e. all but the newest
   ``period`` s -- for a few penalties toward the running model and keeps each one's
   worst error on those newest samples (held out): the estimate's record out of sample,
   one per penalty (``ChannelState.held``).  The candidate is the penalty that never
   predicted much worse than the best of them, block by block (:data:`TIE`);
2. judges it against the running model over the last ``window`` s (a channel in which no
   change was seen: the ``forgetting_time``), both run from the memory the commands
   before left, by the worst ``|y - prediction|`` (the error tracking inherits): it is
   swapped in when that is below ``(1 - margin)`` times the running model's, the
   estimate's record over that span (half the window in the forgetting time after a
   change) beat the running model by the margin or tied it on every block (new ground
   both missed decides nothing: the running model's misses there recur, the estimate's
   do not), it does not make the command rougher (its slope just after a reversal not
   near zero where the running model's and the measured one are not:
   :func:`~preisach_ff.core.identification.recursive.rougher`), and it is not a
   refinement too soon: a channel in which no change was seen for :data:`RECOVERY`
   forgetting times swaps at most once per ``refine_interval`` s;
3. folds the newest samples into the estimate.

Why these numbers: a refit that saw one 20 s window and the prior stalled at
0.9-2.2x the after-change model's worst error (issue 32); the estimate keeps a
minute of every sample.  Judged in sample alone (the candidate's error over the
window it was fitted to), a step sequence's candidate fitted to the set points
seen so far missed the next new set point by 6e-2 (the prior: 1.3e-2), and the
channels that do not drift were swapped twice in their first 22 s; out of sample
over the whole window the estimate has to predict new ground before its model
runs.  A refinement judged over 20 s (a step sequence's, 27 s in) missed a set
point 17 s later by 5.9e-2 (the prior: 1.3e-2): with nothing wrong, a candidate has
to have predicted better over all the estimate remembers.  The estimate's mesh and
the samples kept are bounded (``estimate_mesh: 0``, ``sample_rate: 0``: see
:data:`ESTIMATE_MESH`, :data:`MEMORY_BYTES`, :data:`SAMPLES_PER_S`): 468 channels at
1 kHz keep 43 Hz each, on mesh 21 (the normal equations 0.5 MB a channel).

A candidate is written to ``out_dir`` (``candidate-<n>.npy`` and
``candidate-<n>.yaml``: a parameters file of its own with ``channels`` and the
model keys, ``<channel>.<key>`` with several channels); every refit is a line
of ``refits/<channel>.jsonl`` and ``report.json`` summarizes each channel (its
refits, swaps, last refit and errors) and lists the swaps.  Files are written
atomically, mode 0644 as ``preisach-ff identify`` writes them.

The same object runs offline (:func:`.simulation.simulate`: every due channel is
refitted at the end of the chunk in which it fell due, its swap goes to the
bank) and in the ROS node (:mod:`preisach_ff.ros.online_identifier_node`, which
runs :func:`refit_channel` in worker processes within ``cpu_budget``).  ROS-free.
"""

import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..core import identification
from ..core.identification import recursive
from . import build, params_file, schema
from .sample_record import SampleRecord

__all__ = ['OnlineIdentifier', 'Refit', 'ChannelState', 'refit_channel',
           'ESTIMATE_MESH', 'MEMORY_BYTES', 'SAMPLES_PER_S', 'WARN_ERROR', 'RECOVERY', 'TIE']

#: The normal equations of every followed channel together stay below this.
MEMORY_BYTES = 256 * 2 ** 20
#: The estimates' largest mesh (``estimate_mesh: 0``).  One refit (the fold of 5 s of 1 kHz
#: samples and the candidates' solves) costs, on one core here
#: (``scripts/benchmark_live.py --no-offline --mesh-cost``): mesh 20 0.05 s, 30 0.25 s,
#: 40 0.7 s, 60 5 s, 80 23 s; at the mirror's running mesh 100 (config/deformable_mirror.yaml,
#: when ``/**`` gave the estimates its mesh) 5.9 s for the fold alone, at the paper's 400
#: not at all.  The identification's own fits are on mesh 40 (config/identify_*.yaml).
ESTIMATE_MESH = 40
#: Samples per second folded over all channels together (``sample_rate: 0``): about
#: 8 us of a core each at mesh 20 (0.04 s per 5000), so 20000/s is 0.16 of a core.
SAMPLES_PER_S = 20000.0
#: For this many forgetting times after a change of the actuator a channel's swaps are not
#: refinements (``refine_interval``): the estimate is still forgetting the old actuator.
RECOVERY = 5.0
#: A block on which the estimate's record is within this share of the running model's
#: worst error (or better) is a tie: new ground both missed; and a penalty whose worst
#: ratio to the best of them, block by block, is within it of the least is as good.
TIE = 0.05
#: ``/diagnostics`` goes WARN when a channel's running model misses its output by more
#: than this share of the output range (worst ``|y - prediction|`` over ``window``).
WARN_ERROR = 0.1


@dataclass
class Refit:
    """One refit of one channel: number, sample time, scores and, if swapped in, the keys."""

    number: int
    t: float
    samples: int
    channel: str = ''
    running_error: float | None = None
    candidate_error: float | None = None
    swap: bool = False
    keys: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    note: str = ''
    kind: str = 'recursive'
    wall_s: float = 0.0
    cpu_s: float = 0.0

    def report(self) -> dict[str, Any]:
        """Return the refit as a JSON-serializable dict."""
        return {'number': self.number, 'channel': self.channel, 't': self.t,
                'samples': self.samples, 'running_error': self.running_error,
                'candidate_error': self.candidate_error, 'swap': self.swap, 'kind': self.kind,
                'files': self.files, 'note': self.note, 'wall_s': self.wall_s,
                'cpu_s': self.cpu_s}


def _running(compensator, name):
    """Return the running model of a channel as an identification Model, and its keys."""
    own = schema.channel_values(compensator, name)
    m = build.build_model(own, None, 'compensator')
    return identification.Model(m.weights, m.reversible, m.n, m.mode, tuple(m.u_range),
                                tuple(m.y_range)), own


@dataclass
class ChannelState:
    """
    What the identifier knows of one channel: its estimate, memories and scores.

    ``folded`` is the sample time through which the estimate has folded;
    ``window_memory`` the normalized memory prefix at ``window_t`` (the start of
    the judged window); ``wrong`` whether the running model missed the newest samples
    by more than ``warn_error`` of its output range (then its swaps are no refinements);
    ``baseline`` the running model's error when it began to
    run (its candidate error), against which the error's growth is measured;
    ``held`` the estimate's record out of sample: ``(start, end, error)`` of each
    refit's newest samples, the worst ``|y - prediction|`` of the candidate fitted
    before them.
    """

    name: str
    estimate: Any = None
    folded: float = -math.inf
    window_memory: list = field(default_factory=list)
    window_t: float = -math.inf
    refits: int = 0
    swaps: int = 0
    gaps: int = 0
    last_refit_t: float | None = None
    last_swap_t: float | None = None
    running_error: float | None = None
    candidate_error: float | None = None
    baseline: float | None = None
    change_t: float = -math.inf
    wrong: bool = False
    held: list = field(default_factory=list)
    cpu_s: float = 0.0
    note: str = ''

    def growth(self) -> float:
        """Return how much the running model's error grew since it began to run (1: not)."""
        if self.running_error is None or not self.baseline:
            return math.inf
        return self.running_error / self.baseline

    def summary(self) -> dict[str, Any]:
        """Return the channel's line of ``report.json``."""
        return {'refits': self.refits, 'swaps': self.swaps, 'last_refit_t': self.last_refit_t,
                'last_swap_t': self.last_swap_t, 'running_error': self.running_error,
                'candidate_error': self.candidate_error, 'cpu_s': self.cpu_s,
                'gaps': self.gaps, 'note': self.note}


def refit_channel(state: ChannelState, values: Mapping[str, Any],
                  compensator: Mapping[str, Any], t: np.ndarray, u: np.ndarray,
                  y: np.ndarray, number: int) -> tuple[ChannelState, Refit]:
    """
    Refit one channel on its samples ``(t, u, y)`` (from its window's start on).

    ``y`` is NaN at the path's points without an output (a decimated path's
    extremes, :meth:`OnlineIdentifier.add`): they carry the memory only.  Pure:
    returns the channel's new state and the :class:`Refit` (no files; the node
    runs it in a worker process).  Never raises for data that cannot be fitted
    (the refit says why in ``note``).
    """
    start, cpu = time.perf_counter(), time.process_time()
    out = Refit(number, float(t[-1]) if len(t) else 0.0, int(np.isfinite(y).sum()),
                state.name)
    try:
        _refit(state, values, compensator, t, u, y, out)
    except (identification.IdentificationError, ValueError, np.linalg.LinAlgError) as err:
        out.note = f'no refit: {err}'
    out.wall_s = time.perf_counter() - start
    out.cpu_s = time.process_time() - cpu
    state.refits += 1
    state.last_refit_t = out.t
    state.cpu_s += out.cpu_s
    state.note = out.note
    return state, out


def _same_frame(a, b):
    return a.mesh == b.mesh and a.mode == b.mode and tuple(a.input_range) == \
        tuple(b.input_range)


def _refit(state, values, compensator, t, u, y, out):
    running, own = _running(compensator, state.name)
    est = state.estimate
    if est is None or not _same_frame(est.prior, running):
        if est is not None:
            out.note = 'the running model\'s mesh, mode or input range changed: estimate ' \
                       'restarted; '
            state.gaps += 1
        prior = identification.Prior.of(running)
        est = state.estimate = recursive.RecursiveEstimate(
            prior, values['forgetting_time'], values['_mesh'], own['initial_state'])
        state.window_memory = recursive.initial_memory(own['initial_state'])
        if math.isfinite(state.folded):      # the memory is that of the samples walked
            est.memory = recursive.walk(est.memory, est.x(u[t <= state.folded]))
    est.anchor(running)
    end = float(t[-1])
    # the judged window: from the last `window` s (a refinement: the forgetting time); its
    # memory walked up to its start
    w0 = max(end - _judged_span(state, values, end), state.change_t)
    leaving = (t > state.window_t) & (t <= w0)
    if np.any(leaving):
        state.window_memory = recursive.walk(state.window_memory, est.x(u[leaving]))
    state.window_t = max(state.window_t, w0)
    win = t > state.window_t
    new = t > state.folded
    if not np.any(new):
        raise ValueError('no new samples')
    tw, uw, yw = t[win], u[win], y[win]
    newest = (tw > state.folded)
    judged, held = _judge(est, running, state, values, tw, uw, yw, newest, own, out)
    if est.fold(t[new], u[new], y[new], held) and state.change_t < end - values['window']:
        state.change_t = est.change_t - 1e-9    # judged from the change on
        state.held = []     # the estimates before it knew nothing of the new actuator
        out.note += '; the actuator changed (the estimate missed two blocks in a row, the ' \
                    f'first by {est.changed_by:.1f}x its usual): the samples before count less'
    state.folded = end
    if judged is None:
        return
    out.keys = dict(judged.model_keys(''), _weights=judged.weights)
    out.swap = bool(values['apply'])


def _settled(state: ChannelState, values: Mapping[str, Any], end: float) -> bool:
    """Return whether no change was seen for :data:`RECOVERY` forgetting times (a refinement)."""
    return not state.wrong and end - state.change_t > RECOVERY * values['forgetting_time']


def _judged_span(state: ChannelState, values: Mapping[str, Any], end: float) -> float:
    """Return the seconds over which a candidate is judged: ``window``, a refinement longer."""
    if _settled(state, values, end):
        return max(values['window'], values['forgetting_time'])
    return values['window']


def _judge(est, running, state, values, t, u, y, newest, own, out):
    """Return the candidate if it beats the running model (module docstring), else None."""
    prefix = state.window_memory
    # predicted along the whole path (its memory), compared where an output was measured
    data = np.isfinite(y)
    path = u
    t, u, y, newest = t[data], u[data], y[data], newest[data]
    run_pred = recursive.predict(running, prefix, path)[data]
    e_run = np.abs(y - run_pred)
    out.running_error = state.running_error = float(np.max(e_run))
    if state.baseline is None:
        state.baseline = out.running_error
    if est.samples == 0:
        out.note += 'first samples folded (the estimate starts)'
        return None, None
    tried = []
    for rel, model in est.candidates():
        pred = recursive.predict(model, prefix, path)[data]
        e = np.abs(y - pred)
        tried.append((rel, model, pred, e, float(np.max(e[newest])),
                      float(np.sqrt(np.mean(e[newest] ** 2)))))
    # the residual of the fold (a change?): the best of the candidates on the newest samples
    held = min(c[5] for c in tried)
    # a running model that misses the newest samples by more than warn_error of the output
    # range (what /diagnostics warns of) is wrong, not refined: a stale model at the start,
    # a change before the estimate learned its usual residual
    lo, hi = running.output_range
    state.wrong = bool(np.max(e_run[newest]) > values['warn_error'] * (hi - lo))
    # the estimate's record out of sample, one per candidate (penalty): each refit's
    # candidate on the newest samples, fitted before them
    state.held = [h for h in state.held if h[1] > state.window_t + 1e-9]
    state.held.append((float(state.folded), float(t[-1]), [c[4] for c in tried]))
    span_s = _judged_span(state, values, float(t[-1]))
    if t[-1] - t[0] < 0.5 * span_s:
        out.note += f'{t[-1] - t[0]:.3g} s of samples, judging needs {0.5 * span_s:.3g} s'
        return None, held
    # the candidate: the penalty that never predicted much worse than the best of them, block
    # by block (each block counts alike, the one of a change too), then the best in sample
    regret = [max(h[2][k] / max(min(h[2]), 1e-300) for h in state.held)
              for k in range(len(tried))]
    near = [k for k in range(len(tried)) if regret[k] <= (1.0 + TIE) * min(regret)]
    best = min(near, key=lambda k: float(np.max(tried[k][3])))
    rel, model, pred, e, _, _ = tried[best]
    unseen = max(h[2][best] for h in state.held)
    out.candidate_error = state.candidate_error = float(np.max(e))
    lo, hi = running.input_range
    rough, ratio = recursive.rougher(u, y, pred, run_pred, 4.0 * (hi - lo) / running.mesh)
    # out of sample: over the refits' newest samples since the record starts, the worst
    # error of the candidates fitted before them against the running model's there
    start = max(state.held[0][0], t[0])
    span = t[-1] - start
    unseen_run = float(np.max(e_run[t > start]))
    keep = 1.0 - values['margin']
    better = out.candidate_error < keep * out.running_error
    # the whole span, or half the window after a change (the running model is plainly wrong)
    need = span_s * (0.5 if t[-1] - state.change_t < values['forgetting_time'] else 1.0)
    long_enough = span >= 0.95 * need
    # beaten by the margin on its worst, or a tie nowhere lost: new ground both missed
    # decides nothing, the running model's misses there recur, the estimate's do not
    block_run = [float(np.max(e_run[(t > h[0]) & (t <= h[1])], initial=0.0))
                 for h in state.held]
    lost = max((h[2][best] / r for h, r in zip(state.held, block_run) if r > 0.0),
               default=math.inf)
    proven = long_enough and (unseen < keep * unseen_run or lost <= 1.0 + TIE)
    out.note += (f'max |y - prediction| {out.candidate_error:.3e} (penalty {rel:g}), the '
                 f'running model {out.running_error:.3e} over the last {t[-1] - t[0]:.3g} s; '
                 f'out of sample {unseen:.3e} against {unseen_run:.3e} over {span:.3g} s '
                 f'(at most {lost:.2f}x it on a block)')
    if better and not proven:
        out.note += ('; not swapped: the estimate did not beat the running model by the '
                     'margin on samples it had not seen, nor tie it on every block')
    if better and rough:
        out.note += (f'; not swapped: rougher (its slope after a reversal {ratio:.2f}x the '
                     'running model\'s)')
    # a channel that has not changed (or not for five forgetting times): a refinement
    since_swap = math.inf if state.last_swap_t is None else t[-1] - state.last_swap_t
    early = _settled(state, values, float(t[-1])) and since_swap < values['refine_interval']
    if better and proven and not rough and early:
        out.note += (f'; not swapped: a refinement {since_swap:.3g} s after the last swap '
                     f'(refine_interval {values["refine_interval"]:g} s)')
    if better and proven and not rough and not early:
        state.baseline = out.candidate_error
        return model, held
    return None, held


class OnlineIdentifier:
    """
    The identifier of a compensator's channels (module docstring).

    Parameters
    ----------
    values : dict
        Validated ``online_identifier`` parameters.
    compensator : dict
        The compensator's validated parameters when the identifier starts.
    rate : float
        Sample rate (Hz) of the pairs.

    """

    def __init__(self, values: Mapping[str, Any], compensator: Mapping[str, Any],
                 rate: float) -> None:
        self.values = dict(values)
        names = list(compensator['channels'])
        chosen = [c for c in values['channels'] if c] or names
        unknown = [c for c in chosen if c not in names]
        if unknown:
            raise schema.ConfigError('online_identifier', 'channels', f'no channel '
                                     f'{unknown[0]!r} (channels are {names})')
        self.channels = chosen
        self.columns = [names.index(c) for c in chosen]
        self.compensator = dict(compensator)
        self.out_dir = os.path.abspath(values['out_dir'])
        self.rate = float(rate)
        self.values['_mesh'] = self.estimate_mesh(compensator)
        per_s = values['sample_rate'] or min(rate, SAMPLES_PER_S / len(chosen))
        self.decimation = max(1, int(round(rate / per_s)))
        self.states = {c: ChannelState(c) for c in chosen}
        self.refits: list[Refit] = []
        self.swaps = 0
        self.number = 0
        self._rows = SampleRecord(len(chosen), self.decimation)
        self._next = {c: None for c in chosen}
        self._unreported = 0

    def estimate_mesh(self, compensator: Mapping[str, Any]) -> int:
        """
        Return the estimates' mesh: ``estimate_mesh``, or the running model's within the bounds.

        Bounds: at most :data:`ESTIMATE_MESH`, and the normal equations of every
        followed channel within :data:`MEMORY_BYTES`.  An ``estimate_mesh`` given
        beyond the memory bound is refused (a :class:`~.schema.ConfigError` saying
        how much it would take).
        """
        def size(m):
            return len(self.channels) * 8 * (m * (m + 1) // 2 + m) ** 2

        given = int(self.values['estimate_mesh'])
        if given:
            if size(given) > MEMORY_BYTES:
                raise schema.ConfigError(
                    'online_identifier', 'estimate_mesh',
                    f'{given} for {len(self.channels)} channel(s) needs '
                    f'{size(given) / 2 ** 20:.0f} MB of normal equations, above '
                    f'{MEMORY_BYTES / 2 ** 20:.0f} MB: give a smaller one (or 0: the largest '
                    'within the bound)')
            return given
        m = min(ESTIMATE_MESH, max(schema.channel_values(compensator, c)['mesh']
                                   for c in self.channels))
        while m > 4 and size(m) > MEMORY_BYTES:
            m -= 1
        return m

    # ------------------------------------------------------------------ samples
    def add(self, t: Any, u: Any, y: Any) -> list[str]:
        """
        Append samples: ``t`` (k,), ``u`` and ``y`` (k, followed channels), in time order.

        Every ``decimation``-th sample is kept, with the path's extremes between
        (:class:`~.sample_record.SampleRecord`).  Returns the channels whose refit is due.
        """
        if self._rows.add(t, u, y):
            for c in self.channels:
                if self._next[c] is None:
                    self._next[c] = self._rows.t[0] + self.values['period']
        return self.due()

    def due(self) -> list[str]:
        """List the channels whose refit has fallen due: ``period`` s of samples since the last."""
        if not len(self._rows.t):
            return []
        last = self._rows.t[-1]
        return [c for c in self.channels if self._next[c] is not None and last >= self._next[c]]

    def samples(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return copies of channel ``name``'s samples from its window's start (or folded)."""
        state = self.states[name]
        k = self.channels.index(name)
        since = min(state.window_t, state.folded)
        rows = self._rows
        sl = slice(int(np.searchsorted(rows.t, since, side='right')), len(rows.t))
        return rows.t[sl].copy(), rows.u[sl, k].copy(), rows.y[sl, k].copy()

    def _trim(self):
        """Drop the samples every channel's window and estimate have passed."""
        keep_from = min(min(s.window_t, s.folded) for s in self.states.values())
        first = int(np.searchsorted(self._rows.t, keep_from, side='right'))
        if first > 0:
            self._rows.drop(first)

    def priority(self) -> list[str]:
        """
        Return the due channels in the order of their refits.

        Those never refitted first; then those whose running model's error grew
        by more than a candidate must beat it by (``1 / (1 - margin)``), the most
        grown first; then the rest in the order they fell due.  A growth within
        the margin is the window's noise: ranked by it, 54 refits of 180 s of the
        mirror (which does not drift) went to a few channels, one of them 14 times,
        while the others waited.
        """
        due = self.due()
        grown = 1.0 / (1.0 - self.values['margin'])

        def key(c):
            s = self.states[c]
            g = s.growth()
            return (s.refits > 0, -(g if g > grown else 1.0), self._next[c])
        return sorted(due, key=key)

    # ------------------------------------------------------------------ refits
    def prepare(self, name: str) -> tuple:
        """Return the arguments of :func:`refit_channel` for channel ``name`` (and plan next)."""
        t = self.samples(name)
        if len(t[0]):
            self._next[name] = t[0][-1] + self.values['period']
        self.number += 1
        return (self.states[name], self.values, self.compensator) + t + (self.number,)

    def finish(self, state: ChannelState, refit: Refit) -> Refit:
        """Take a refit's result: its state, files, report; return it (``keys`` prefixed)."""
        self.states[state.name] = state
        if refit.keys:
            refit.files = self._write(state.name, refit)
            refit.keys['density'] = refit.files['density']
            prefix = '' if len(self.compensator['channels']) == 1 else f'{state.name}.'
            refit.keys = {prefix + k: v for k, v in refit.keys.items()}
            if refit.swap:
                self.swaps += 1
                state.swaps += 1
                state.last_swap_t = refit.t
        self.refits.append(refit)
        self._log(refit)
        self._unreported += 1
        if refit.keys or self._unreported >= max(1, len(self.channels) // 10):
            self.close()
        self._trim()
        return refit

    def close(self) -> None:
        """Write ``report.json`` now (after a tenth of the channels' refits it is anyway)."""
        self._unreported = 0
        self._report()

    def refit(self, name: str | None = None,
              compensator: Mapping[str, Any] | None = None) -> Refit:
        """Refit channel ``name`` (default the first due) here; return the :class:`Refit`."""
        if compensator is not None:
            self.compensator = dict(compensator)
        if name is None:
            name = (self.priority() or self.channels)[0]
        state, refit = refit_channel(*self.prepare(name))
        return self.finish(state, refit)

    def applied(self, keys: Mapping[str, Any]) -> None:
        """Take keys set on the compensator (a swap) into the running parameters."""
        self.compensator = schema.validate('compensator', {**self.compensator, **keys})

    # ------------------------------------------------------------------ files
    def _write(self, name, refit):
        """Write ``candidate-<n>.npy`` and a loadable ``.yaml``; return their paths."""
        stem = os.path.join(self.out_dir, f'candidate-{refit.number:04d}')
        npy = stem + '.npy'
        weights = refit.keys.pop('_weights')
        write(npy, lambda f: np.save(f, weights), binary=True)
        keys = dict(refit.keys, density=npy)
        channels = self.compensator['channels']
        body: dict[str, Any] = {'channels': list(channels)}
        if len(channels) == 1:
            body.update(keys)
        else:
            body.update({f'{name}.{k}': v for k, v in keys.items()})
        doc = {'compensator': {'ros__parameters': body}}
        write(stem + '.yaml', lambda f: params_file.dump_file(doc, f))
        return {'density': npy, 'yaml': stem + '.yaml'}

    def _log(self, refit):
        """Append the refit to ``refits/<channel>.jsonl``."""
        path = os.path.join(self.out_dir, 'refits', f'{refit.channel}.jsonl')
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fresh = not os.path.exists(path)
        with open(path, 'a') as f:
            f.write(json.dumps(refit.report()) + '\n')
        if fresh:
            os.chmod(path, FILE_MODE)

    def _report(self):
        """Write ``report.json``: the summary of every channel and the swaps."""
        doc = {'apply': self.values['apply'], 'swaps': self.swaps,
               'refit_count': len(self.refits),
               'cpu_s': sum(s.cpu_s for s in self.states.values()),
               'channels': {c: s.summary() for c, s in self.states.items()},
               'refits': [r.report() for r in self.refits if r.keys]}
        write(os.path.join(self.out_dir, 'report.json'), lambda f: json.dump(doc, f, indent=1))


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Mode of the identifier's files (as ``open`` gives them: 0644 under the usual umask).
FILE_MODE = 0o666 & ~_umask()


def write(path: str, fill: Any, binary: bool = False) -> None:
    """Write ``path`` atomically (:func:`.params_file.write_atomic`), mode :data:`FILE_MODE`."""
    params_file.write_atomic(path, fill, binary=binary)
    os.chmod(path, FILE_MODE)


def channel_keys(keys: Mapping[str, Any], channels: Sequence[str]) -> dict[str, dict]:
    """Return a swap's keys per channel (``<channel>.<key>``, or plain with one channel)."""
    out: dict[str, dict] = {}
    for k, v in keys.items():
        name, _, key = k.rpartition('.')
        out.setdefault(name or channels[0], {})[key] = v
    return out
