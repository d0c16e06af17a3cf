"""
The data of one compensation run, as simulated or read back from a recording.

:class:`Run` holds the signals the run contract (:mod:`.contract`) names, one
column per channel, what the run lost (:class:`Losses`, counted by
:func:`.pairing.pair`) and where it was read from (:class:`Source`);
:func:`run_info` the experiment keys of metrics.json and of the recording's
metadata record.  Nothing here builds a model: the recorder and the readers
import it without numba.
"""

from dataclasses import dataclass, field
import json
from typing import Any, Mapping

import numpy as np

from ..core import metrics
from .contract import INFO_KEYS

__all__ = ['Run', 'Losses', 'Source', 'run_info']


def run_info(params: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Return the experiment keys of metrics.json from validated node parameters."""
    comp, ref = params['compensator'], params['reference_generator']
    info = {key: comp[key] for key in INFO_KEYS[:-1]}
    info['reference_rate_hz'] = ref['rate']
    info['amplitude'] = ref['amplitude'] if ref['signal'] in ('chirp', 'sine') else None
    return info


@dataclass
class Losses:
    """
    What a run lost: its samples missing, by kind (all 0 for a complete run).

    ``references`` counts the references received; ``missing_references`` the
    holes in the reference grid (a stamp step of k periods on the grid, k >= 2,
    and at most the reference timeout: k - 1 samples never arrived,
    :class:`~.pairing.StampGrid`),
    ``missing_commands`` the references without a state, ``missing_outputs``
    the states without an output; ``longest_miss_run`` is the longest run of
    consecutive grid samples lacking any of the three; ``order_paired`` counts
    outputs paired by order because no output stamp matches a reference.
    """

    references: int = 0
    missing_references: int = 0
    missing_commands: int = 0
    missing_outputs: int = 0
    longest_miss_run: int = 0
    order_paired: int = 0

    #: The loss counts, as metrics.json and the summaries report them.
    COUNTS = ('missing_references', 'missing_commands', 'missing_outputs',
              'longest_miss_run', 'order_paired')

    @property
    def missing(self) -> int:
        """Return the number of samples lost anywhere (0 for a complete run)."""
        return self.missing_references + self.missing_commands + self.missing_outputs

    def counts(self) -> dict[str, int]:
        """Return ``{name: count}`` of :attr:`COUNTS` with the reference count."""
        return {'references': self.references,
                **{name: getattr(self, name) for name in self.COUNTS}}

    def describe(self) -> list[str]:
        """Return the loss accounting as summary lines (and the order pairs, if any)."""
        lines = [f'{self.references} references; missing: {self.missing_references} '
                 f'references, {self.missing_commands} commands, {self.missing_outputs} '
                 f'outputs; longest run of misses {self.longest_miss_run}']
        if self.order_paired:
            lines.append(f'{self.order_paired} outputs paired by order (their stamps match '
                         'no reference)')
        return lines


@dataclass
class Source:
    """
    Where a run was read from: ``''`` and nothing else for a simulated run.

    ``path`` is the recording; ``topics`` the recorded topic of each role
    (``reference``, ``state``, ``output``); ``counts`` the messages of every
    topic recorded; ``skipped`` the topics not decoded; ``truncated`` the
    ``(file, reason)`` of each file read only up to its damage.
    """

    path: str = ''
    topics: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    truncated: list = field(default_factory=list)

    def describe(self) -> list[str]:
        """Return the topics read and skipped, and each truncation, as summary lines."""
        if not self.path:
            return []
        topics = ', '.join(f'{role} {name}' for role, name in self.topics.items())
        return ([f'topics: {topics}; skipped: {", ".join(self.skipped) or "none"}']
                + [f'TRUNCATED recording: {path} {reason}' for path, reason in self.truncated])

    def report(self) -> dict[str, Any]:
        """Return the topics and truncated files for metrics.json."""
        return {'topics': dict(self.topics), 'skipped_topics': list(self.skipped),
                'truncated': [path for path, _ in self.truncated]}


@dataclass
class Run:
    """
    Recorded signals of one run, one column per channel.

    ``t`` are the reference sample times from 0; ``r``, ``u``, ``y_model``
    (``y*``) and ``y`` have shape ``(samples, channels)``; ``frequency`` is the
    chirp's instantaneous frequency per sample or ``None``; ``info`` holds the
    experiment keys (:data:`~.contract.INFO_KEYS`, ``None`` where unknown) and
    the reference ``amplitude``; ``models`` the model announcements of the run
    (JSON texts, see :meth:`model_spans`), ``stamp0_ns`` the stamp of ``t = 0``;
    ``losses`` the samples it lost (:class:`Losses`), ``source`` the recording
    it was read from (:class:`Source`, empty for a simulated run).
    """

    channels: list
    t: np.ndarray
    r: np.ndarray
    u: np.ndarray
    y_model: np.ndarray
    y: np.ndarray
    frequency: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    models: list = field(default_factory=list)
    stamp0_ns: int = 0
    losses: Losses = field(default_factory=Losses)
    source: Source = field(default_factory=Source)

    @property
    def stamps_ns(self) -> np.ndarray:
        """Return the stamp of each sample (int64 ns): ``stamp0_ns`` + ``t``."""
        return np.round(self.t * 1e9).astype(np.int64) + self.stamp0_ns

    @property
    def complete(self) -> bool:
        """Return whether no sample is missing and no recorded file was truncated."""
        return self.losses.missing == 0 and not self.source.truncated

    def accounting(self) -> dict[str, Any]:
        """Return the loss counts and the source's topics, as metrics.json reports them."""
        return {**self.losses.counts(), **self.source.report()}

    def describe(self) -> list[str]:
        """Return the loss accounting and the source as summary lines."""
        return self.losses.describe() + self.source.describe()

    def per_model(self) -> list[dict[str, Any]]:
        """
        Return the errors per model that ran (:meth:`model_spans`), one entry each.

        ``swaps`` (0: the model of the start), ``first``/``end`` (the sample
        indices it answered, ``end`` excluded), ``t_from``/``t_to`` (s),
        ``samples``, the digests per channel, and per channel the tracking error
        ``max|r - y|``, ``rms(r - y)`` and the model error ``max|y - y*|``.  The
        errors follow the summary's rule (:func:`~preisach_ff.core.metrics.compute`):
        the run's first :data:`~preisach_ff.core.metrics.SETTLE_S` (the loop's
        start-up transient) is left out; ``scored`` counts the samples in them
        (``t_scored_from`` the first one's time, None and errors None for a model
        that answered only the transient).
        """
        keep = metrics.settled(self.t)
        out = []
        for first, end, doc in self.model_spans():
            sl = slice(first, end)
            scored = np.flatnonzero(keep[sl]) + first
            entry = {'swaps': doc['swaps'], 'first': first, 'end': end,
                     't_from': float(self.t[first]), 't_to': float(self.t[end - 1]),
                     'samples': end - first, 'scored': int(scored.size),
                     't_scored_from': float(self.t[scored[0]]) if scored.size else None,
                     'digests': {k: v.get('digest') for k, v in doc['channels'].items()},
                     'channels': {}}
            for k, name in enumerate(self.channels):
                e = self.r[scored, k] - self.y[scored, k]
                m = self.y[scored, k] - self.y_model[scored, k]
                entry['channels'][name] = {
                    'max_abs_error': float(np.max(np.abs(e))) if e.size else None,
                    'rms_error': float(np.sqrt(np.mean(e * e))) if e.size else None,
                    'model_max_abs_error': float(np.max(np.abs(m))) if m.size else None}
            out.append(entry)
        return out

    def model_spans(self) -> list[tuple[int, int, dict]]:
        """
        Return ``(first, end, announcement)`` per model that ran: sample index ranges.

        From :attr:`models`, the JSON texts of the model announcements
        (:func:`~.contract.model_event`): a model answers the samples stamped
        after its ``since_ns``.  One span over the run without announcements.
        """
        docs = [json.loads(m) for m in self.models] or [{'swaps': 0, 'since_ns': None,
                                                         'channels': {}}]
        stamps = self.stamps_ns
        firsts = [0 if d['since_ns'] is None else
                  int(np.searchsorted(stamps, d['since_ns'], side='right')) for d in docs]
        ends = firsts[1:] + [len(self.t)]
        return [(a, b, d) for a, b, d in zip(firsts, ends, docs) if b > a]

    def metrics(self, name: str | None = None) -> dict[str, Any]:
        """Return the metrics dict of ``simulate``'s metrics.json for one channel."""
        k = 0 if name is None else self.channels.index(name)
        out = {key: self.info.get(key) for key in INFO_KEYS}
        out['channel'] = self.channels[k]
        out.update(metrics.compute(self.t, self.r[:, k], self.y_model[:, k], self.y[:, k],
                                   frequency=self.frequency))
        out['wall_time_s'] = self.wall_time_s
        return out
