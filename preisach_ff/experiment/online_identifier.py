"""
The online identifier: refits the running model from the loop's own commands and outputs.

:class:`OnlineIdentifier` keeps a bounded window (parameter ``window`` s) of
command/output pairs ``(u, y)`` of one channel and, every ``period`` s of sample
time, refits the model (:func:`preisach_ff.core.identification.identify` on the
running model's mesh, mode and ranges).  Two refits are made on the window
without its newest ``period`` s -- with the running model as prior
(:class:`~preisach_ff.core.identification.Prior`, warm-started from the previous
refit), and of the window alone (when it informs enough of the plane) -- and
scored on those newest samples by the worst ``|y - prediction|`` (the error
tracking inherits); the better is swapped in when its error is below ``(1 -
margin)`` times the running model's.  Every model is run from the memory that
the commands before the window left: their dominant extrema, kept as samples
leave the window, prepend it (so a cell the window does not switch keeps the
state it really has; without that, a reference whose excursions shrink leaves
the refits a wrong offset).  A candidate is
written to ``out_dir`` (``candidate-<n>.npy``, ``candidate-<n>.yaml`` with the
``compensator`` model keys, as ``preisach-ff identify`` writes them: a user can
``ros2 param load`` it or restart with it), and every refit to
``report.json``.

The same object runs offline (:func:`.simulation.simulate`, with an
``online_identifier`` section in the parameters file: the swap goes to the
compensator bank as the parameter set would) and in the ROS node
(:mod:`preisach_ff.ros.online_identifier_node`, which runs :meth:`refit` in a
worker process and sets the returned keys on the compensator).  ROS-free.
"""

import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..core import identification
from ..core.preisach import PreisachModel
from . import build, params_file, schema

__all__ = ['OnlineIdentifier', 'Refit', 'model_keys_of']


@dataclass
class Refit:
    """One refit: its number, sample time, scores and, if swapped in, the keys to set."""

    number: int
    t: float
    samples: int
    running_error: float | None = None
    candidate_error: float | None = None
    swap: bool = False
    keys: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    note: str = ''
    kind: str = ''
    wall_s: float = 0.0
    cpu_s: float = 0.0

    def report(self) -> dict[str, Any]:
        """Return the refit as a JSON-serializable dict."""
        return {'number': self.number, 't': self.t, 'samples': self.samples,
                'running_error': self.running_error, 'candidate_error': self.candidate_error,
                'swap': self.swap, 'kind': self.kind, 'files': self.files, 'note': self.note,
                'wall_s': self.wall_s, 'cpu_s': self.cpu_s}


def model_keys_of(fit: Any, density_path: str) -> dict[str, Any]:
    """Return the compensator model keys of a fit whose weights are in ``density_path``."""
    return {'density': density_path, 'mesh': int(fit.mesh), 'mode': fit.mode,
            'reversible': [0.0] if fit.reversible is None else
            [float(v) for v in fit.reversible],
            'input_range': [float(v) for v in fit.input_range],
            'output_range': [float(v) for v in fit.output_range]}


class OnlineIdentifier:
    """
    Refits of one compensator channel from its commands and outputs (module docstring).

    Parameters
    ----------
    values : dict
        Validated ``online_identifier`` parameters.
    compensator : dict
        The compensator's validated parameters when the identifier starts.
    rate : float
        Sample rate (Hz) of the pairs, for the window's capacity.

    """

    def __init__(self, values: Mapping[str, Any], compensator: Mapping[str, Any],
                 rate: float) -> None:
        self.values = dict(values)
        self.channel = values['channel'] or compensator['channels'][0]
        if self.channel not in compensator['channels']:
            raise schema.ConfigError('online_identifier', 'channel', f'no channel '
                                     f'{self.channel!r} (channels are '
                                     f'{compensator["channels"]})')
        self.compensator = dict(compensator)
        self.out_dir = os.path.abspath(values['out_dir'])
        self._size = int(math.ceil(values['window'] * rate)) + 1
        self._t = np.empty(self._size)
        self._u = np.empty(self._size)
        self._y = np.empty(self._size)
        self._count = 0
        self._next = None
        self.refits: list[Refit] = []
        self.swaps = 0
        self._warm = None
        own = schema.channel_values(compensator, self.channel)
        # the memory of the commands that left the window: their dominant extrema (no
        # density needed; continuous mode wipes out by value)
        self._memory = PreisachModel(np.ones((1, 1)), mode='continuous',
                                     u_range=own['input_range'],
                                     initial=own['initial_state'])

    def __getstate__(self):
        """Pickle without the memory model (a worker process gets the window's prefix)."""
        state = dict(self.__dict__)
        state['_memory'] = None
        return state

    # ------------------------------------------------------------------ samples
    def add(self, t: Any, u: Any, y: Any) -> bool:
        """
        Append pairs ``(t, u, y)`` (arrays of one channel, in time order).

        Returns whether a refit is due (``period`` s of samples since the last).
        """
        t, u, y = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (t, u, y))
        keep = np.isfinite(t) & np.isfinite(u) & np.isfinite(y)
        if np.count_nonzero(keep) > self._size:
            self._memory.run(u[keep][:-self._size])
        t, u, y = t[keep][-self._size:], u[keep][-self._size:], y[keep][-self._size:]
        n = len(t)
        if not n:
            return False
        shift = max(0, self._count + n - self._size)
        if shift:
            self._memory.run(self._u[:shift])
            for a in (self._t, self._u, self._y):
                a[:self._count - shift] = a[shift:self._count]
            self._count -= shift
        for a, v in ((self._t, t), (self._u, u), (self._y, y)):
            a[self._count:self._count + n] = v
        self._count += n
        if self._next is None:
            self._next = self._t[0] + self.values['period']
        return self.due

    @property
    def due(self) -> bool:
        """Return whether a refit is due."""
        return self._next is not None and self._count > 0 \
            and self._t[self._count - 1] >= self._next

    def window(self) -> tuple[np.ndarray, ...]:
        """
        Return copies of the window's ``(t, u, y)`` and its ``prefix``.

        ``prefix`` is the input path that puts a model from its initial memory
        into the memory the commands before the window left: the reversal
        points still in effect, then the last input (the staircase does not
        depend on the density, see
        :meth:`~preisach_ff.core.preisach.PreisachModel.take_memory`).
        """
        k = self._count
        memory = self._memory
        prefix = np.array([u for u, _ in memory.reversals] + [memory.input])
        return self._t[:k].copy(), self._u[:k].copy(), self._y[:k].copy(), prefix

    # ------------------------------------------------------------------ refits
    def _running_model(self, values):
        own = schema.channel_values(values, self.channel)
        return build.build_model(own, None, 'compensator')

    def refit(self, window: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
              compensator: Mapping[str, Any] | None = None) -> Refit:
        """
        Refit on ``window`` (default the present one) against the running model.

        ``compensator`` is the compensator's present parameters (default the
        last known).  Returns the :class:`Refit`; with ``swap`` set, its
        ``keys`` are the parameters to set on the compensator.  Never raises
        for data that cannot be fitted (the refit says why in ``note``).
        """
        start, cpu = time.perf_counter(), time.process_time()
        if compensator is not None:
            self.compensator = dict(compensator)
        t, u, y, prefix = self.window() if window is None else window
        if len(t):
            self._next = t[-1] + self.values['period']
        out = Refit(len(self.refits) + 1, float(t[-1]) if len(t) else 0.0, len(t))
        try:
            self._refit(t, u, y, prefix, out)
        except (identification.IdentificationError, ValueError) as err:
            out.note = f'no refit: {err}'
        out.wall_s = time.perf_counter() - start
        out.cpu_s = time.process_time() - cpu
        self.refits.append(out)
        self._report()
        return out

    def _refit(self, t, u, y, prefix, out):
        values = self.compensator
        own = schema.channel_values(values, self.channel)
        running = self._running_model(values)
        span = t[-1] - t[0] if len(t) else 0.0
        if span < 0.5 * self.values['window']:
            raise ValueError(f'{span:.3g} s of samples, a refit needs half the window '
                             f'({0.5 * self.values["window"]:g} s)')
        # the memory before the window: its few prefix samples carry the running model's
        # outputs (a handful among thousands of measured ones)
        running.reset(own['initial_state'])
        y = np.r_[running.run(prefix), y]
        u = np.r_[prefix, u]
        holdout = min(0.5, self.values['period'] / span)
        split = len(prefix) + int(len(t) * (1.0 - holdout))
        holdout = (len(u) - split) / len(u)
        first = identification.memory_start(u)
        lo = max(split, first)
        if len(u) - lo < 10:
            raise ValueError('the newest samples never reach the input\'s extremes')

        def score(model):
            model.reset(own['initial_state'])
            return _score(y[lo:] - model.run(u)[lo:])
        out.running_error = score(running)
        scored = []
        for fit in self._fits(u, y, own, holdout, running):
            scored.append((score(PreisachModel(
                fit.weights, mode=fit.mode, u_range=fit.input_range,
                y_range=fit.output_range, reversible=fit.reversible)), len(scored), fit))
        if not scored:
            raise ValueError('no fit of the window')
        out.candidate_error, chosen, fit = min(scored)
        out.kind = 'alone' if len(scored) == 2 and chosen == 1 or fit.metrics.get(
            'informed_share') is None else 'prior'
        self._warm = scored[0][2]        # the prior's fit warm-starts the next
        better = out.candidate_error < (1.0 - self.values['margin']) * out.running_error
        out.note = (f'{out.kind} refit: max |y - prediction| {out.candidate_error:.3e}, the '
                    f'running model {out.running_error:.3e} on the newest {len(u) - lo} '
                    'samples')
        if not better:
            return
        out.files = self._write(fit, out.number)
        keys = model_keys_of(fit, out.files['density'])
        prefix = '' if len(values['channels']) == 1 else f'{self.channel}.'
        out.keys = {prefix + k: v for k, v in keys.items()}
        out.swap = bool(self.values['apply'])
        if out.swap:
            self.swaps += 1

    def _fits(self, u, y, own, holdout, running):
        """
        Yield the refits of the window: with the running model as prior, and alone.

        The prior keeps the cells the window does not inform (warm-started from
        the previous refit); the fit of the window alone (toward smoothness)
        forgets what an old model got wrong where the window informs most of
        the plane.  The better of the two on the newest samples is the
        candidate.  A fit that cannot be made (e.g. alone on a window that
        leaves most of the plane unswitched) is left out.
        """
        kwargs = dict(mesh=own['mesh'], mode=own['mode'], holdout=holdout,
                      input_range=own['input_range'], output_range=own['output_range'])
        prior = identification.Prior(weights=running.weights, reversible=running.reversible,
                                     mesh=running.n, mode=running.mode,
                                     input_range=running.u_range,
                                     output_range=running.y_range)
        warm = self._warm if self._warm is not None and self._warm.mesh == running.n else None
        for options in ({'prior': prior, 'warm_start': warm}, {}):
            try:
                yield identification.identify(u, y, **options, **kwargs)
            except identification.IdentificationError:
                continue

    # ------------------------------------------------------------------ files
    def _write(self, fit, number):
        """Write ``candidate-<n>.npy`` and ``.yaml`` atomically; return their paths."""
        os.makedirs(self.out_dir, exist_ok=True)
        stem = os.path.join(self.out_dir, f'candidate-{number:04d}')
        npy = stem + '.npy'
        params_file.write_atomic(npy, lambda f: np.save(f, fit.weights), binary=True)
        keys = model_keys_of(fit, npy)
        channels = self.compensator['channels']
        body = dict(keys) if len(channels) == 1 else {self.channel: keys}
        doc = {'compensator': {'ros__parameters': body}}
        params_file.write_atomic(stem + '.yaml', lambda f: params_file.dump_file(doc, f))
        return {'density': npy, 'yaml': stem + '.yaml'}

    def _report(self):
        """Write ``report.json`` (every refit so far) atomically."""
        os.makedirs(self.out_dir, exist_ok=True)
        doc = {'channel': self.channel, 'swaps': self.swaps, 'apply': self.values['apply'],
               'refits': [r.report() for r in self.refits]}
        params_file.write_atomic(os.path.join(self.out_dir, 'report.json'),
                                 lambda f: json.dump(doc, f, indent=2))


def _score(e):
    return float(np.max(np.abs(e))) if len(e) else math.nan
