"""
The data of one compensation run, as simulated or read back from a recording.

:class:`Run` holds the signals the run contract (:mod:`.contract`) names, one
column per channel; :func:`run_info` the experiment keys of metrics.json and
of the recording's metadata record.  Nothing here builds a model: the recorder
and the readers import it without numba.
"""

from dataclasses import dataclass, field
import json
from typing import Any, Mapping

import numpy as np

from ..core import metrics
from .contract import INFO_KEYS

__all__ = ['Run', 'run_info']


def run_info(params: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Return the experiment keys of metrics.json from validated node parameters."""
    comp, ref = params['compensator'], params['reference_generator']
    info = {key: comp[key] for key in INFO_KEYS[:-1]}
    info['reference_rate_hz'] = ref['rate']
    info['amplitude'] = ref['amplitude'] if ref['signal'] in ('chirp', 'sine') else None
    return info


@dataclass
class Run:
    """
    Recorded signals of one run, one column per channel.

    ``t`` are the reference sample times from 0; ``r``, ``u``, ``y_model``
    (``y*``) and ``y`` have shape ``(samples, channels)``; ``frequency`` is the
    chirp's instantaneous frequency per sample or ``None``; ``info`` holds the
    experiment keys (:data:`~.contract.INFO_KEYS`, ``None`` where unknown) and
    the reference ``amplitude``; ``models`` the model announcements of the run
    (JSON texts, see :meth:`model_spans`), ``stamp0_ns`` the stamp of ``t = 0``.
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

    def per_model(self) -> list[dict[str, Any]]:
        """
        Return the errors per model that ran (:meth:`model_spans`), one entry each.

        ``swaps`` (0: the model of the start), ``t_from``/``t_to`` (s),
        ``samples``, the digests per channel, and per channel the tracking error
        ``max|r - y|``, ``rms(r - y)`` and the model error ``max|y - y*|``.
        """
        out = []
        for first, end, doc in self.model_spans():
            sl = slice(first, end)
            entry = {'swaps': doc['swaps'], 't_from': float(self.t[first]),
                     't_to': float(self.t[end - 1]), 'samples': end - first,
                     'digests': {k: v.get('digest') for k, v in doc['channels'].items()},
                     'channels': {}}
            for k, name in enumerate(self.channels):
                e = self.r[sl, k] - self.y[sl, k]
                entry['channels'][name] = {
                    'max_abs_error': float(np.max(np.abs(e))),
                    'rms_error': float(np.sqrt(np.mean(e * e))),
                    'model_max_abs_error': float(np.max(np.abs(self.y[sl, k]
                                                               - self.y_model[sl, k])))}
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
        stamps = np.round(self.t * 1e9).astype(np.int64) + self.stamp0_ns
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
