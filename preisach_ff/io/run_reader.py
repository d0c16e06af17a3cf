"""
Replay analysis of a recorded compensation run (ROS-free).

Reads what the ``recorder`` node, ``preisach-ff simulate`` or ``ros2 bag record
-s mcap`` wrote -- an ``.mcap`` file or a bag directory of split files -- and
decodes only the reference, compensator state and plant output topics (every
other topic is skipped and listed), each message read in place while its names
are those of the message before (:class:`~preisach_ff.io.cdr.JointStateCodec`,
the common case), any other with ``mcap_ros2``.  The three streams are paired by stamp
(:func:`~preisach_ff.experiment.contract.pair`): the state and the output of a
sample carry its reference's stamp; outputs stamped otherwise (a plant that
stamps the receive time) fall back to order.  What is missing is counted, not
hidden.  For a chirp the frequency axis is recovered from the reference's zero
crossings.
"""

import json
import os
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from ..core.metrics import chirp_frequency
from ..experiment import schema
from ..experiment.contract import (DIAGNOSTICS, INFO_KEYS, METADATA_NAME, MODEL_TOPIC, Pairing,
                                   TOPICS, pair, stamp_ns)
from ..experiment.run import Run
from .cdr import decode_string, JointStateCodec
from .reader import open_recording, read_messages, Recording, RecordingError

__all__ = ['RecordingError', 'ROLES', 'Replay', 'resolve_topics', 'replay', 'load',
           'last_diagnostics']

#: The recorded topics a replay needs, by role.
ROLES = ('reference', 'state', 'output')


@dataclass
class Replay:
    """
    A recorded run: the paired samples, what is missing, and what was read.

    ``run`` holds the complete samples; ``pairing`` the
    :class:`~preisach_ff.experiment.contract.Pairing` with the loss counts;
    ``topics`` the recorded topic of each role; ``recording`` the
    :class:`~preisach_ff.io.reader.Recording` (``skipped`` lists the topics not
    decoded).
    """

    run: Run
    pairing: Pairing
    topics: dict
    recording: Recording

    @property
    def complete(self) -> bool:
        """Return whether no sample is missing and no file was truncated."""
        return self.pairing.missing == 0 and not self.recording.truncated

    def describe(self) -> list[str]:
        """Return the loss accounting as summary lines."""
        p = self.pairing
        lines = [f'{p.references} references; missing: {p.missing_references} references, '
                 f'{p.missing_commands} commands, {p.missing_outputs} outputs; longest run '
                 f'of misses {p.longest_miss_run}']
        if p.order_paired:
            lines.append(f'{p.order_paired} outputs paired by order (their stamps match no '
                         'reference)')
        topics = ', '.join(f'{role} {name}' for role, name in self.topics.items())
        lines.append(f'topics: {topics}; skipped: {", ".join(self.recording.skipped) or "none"}')
        lines += [f'TRUNCATED recording: {path} {reason}'
                  for path, reason in self.recording.truncated]
        return lines

    def report(self) -> dict[str, Any]:
        """Return the loss counts and topics for metrics.json."""
        return {**self.pairing.counts(), 'topics': dict(self.topics),
                'skipped_topics': list(self.recording.skipped),
                'truncated': [path for path, _ in self.recording.truncated]}


def _match(recording_topics, role):
    """Return the recorded topic of ``role`` (its name, possibly under a namespace)."""
    suffix = TOPICS[role].recorded.strip('/')
    for topic in sorted(recording_topics):
        name = topic.strip('/')
        if name == suffix or name.endswith('/' + suffix):
            return topic
    return TOPICS[role].recorded


def resolve_topics(recording_topics: Iterable[str],
                   topics: Mapping[str, str | None] | None = None) -> dict[str, str]:
    """
    Return ``{role: recorded topic}`` for :data:`ROLES`.

    ``topics`` maps roles to names given by the user (used as they are, with a
    leading ``/`` added); the others are the contract's names, also found under
    a namespace (``/robot/reference``).
    """
    given = {role: name for role, name in (topics or {}).items() if name}
    return {role: '/' + given[role].lstrip('/') if role in given
            else _match(recording_topics, role) for role in ROLES}


class _Samples:
    """
    Decode one topic's JointState bytes to ``(stamp_ns, names, positions)``.

    In place (:class:`~preisach_ff.io.cdr.JointStateCodec`) while the names are
    those of the message before, which a run's messages are; any other message
    the general way (``mcap_ros2``), whose names the next ones are then read
    against.
    """

    def __init__(self):
        self._codec = None

    def __call__(self, data, general):
        fast = self._codec.decode(data) if self._codec is not None else None
        if fast is not None:
            return fast[0], self._codec.names, fast[1].tolist()
        msg = general(data)
        names = list(msg.name)
        if self._codec is None or names != self._codec.names:
            self._codec = JointStateCodec(names)
        return stamp_ns(msg.header.stamp), names, list(msg.position)


def _in_order(messages):
    return [sample for _, sample in sorted(messages, key=lambda item: item[0])]


def replay(path: str | os.PathLike[str], topics: Mapping[str, str | None] | None = None,
           chirp: bool | None = None, reference_timeout: float | None = None) -> Replay:
    """
    Read and pair a recorded run.

    Parameters
    ----------
    path : str
        An ``.mcap`` file or a rosbag2 bag directory of ``.mcap`` files.
    topics : dict, optional
        Recorded topic names by role (``reference``, ``state``, ``output``) for
        recordings made by other setups; default the contract's names.
    chirp : bool, optional
        Force (True) or forbid (False) the chirp frequency axis; default: detect.
    reference_timeout : float, optional
        A reference stamp step longer than this (s) is a pause, not a loss;
        default the compensator's default ``reference_timeout``.

    Returns
    -------
    Replay

    Raises
    ------
    RecordingError
        When a needed topic is missing (the message lists the topics present),
        or no sample is complete.  A truncated file is read up to its last
        complete message (``recording.truncated`` says so).

    """
    present = open_recording(path).topics
    names = resolve_topics(present, topics)
    topics = list(dict.fromkeys(names.values()))
    decoders: dict[str, Any] = {topic: _Samples() for topic in topics}
    model_topic = next((t for t in sorted(present) if t.strip('/') == MODEL_TOPIC.recorded.strip(
        '/') or t.endswith(MODEL_TOPIC.recorded)), None)
    if model_topic is not None:
        decoders[model_topic] = lambda data, general: decode_string(data)
        topics.append(model_topic)
    recording, messages = read_messages(path, topics, decoders)
    read = recording.describe()
    empty = [name for name in names.values() if not messages[name]]
    if empty:
        raise RecordingError(f'{path}: recording has no messages on {", ".join(empty)}; '
                             f'it has {read}')
    refs, states, outputs = (_in_order(messages[names[role]]) for role in ROLES)
    if reference_timeout is None:
        reference_timeout = schema.defaults('compensator')['reference_timeout']
    channels = refs[0][1]
    try:
        paired = pair(refs, states, outputs, channels, gap_ns=reference_timeout * 1e9)
    except ValueError as err:
        raise RecordingError(f'{path}: {err}; topics {names}') from None
    if len(paired.stamps_ns) < 1:
        raise RecordingError(
            f'{path}: no reference has both a compensator state and an output '
            f'({paired.missing_commands} of {len(refs)} references lack a state, '
            f'{paired.missing_outputs} states lack an output; read {read})')
    metadata = recording.metadata.get(METADATA_NAME, {})
    stamps = paired.stamps_ns
    t = (stamps - stamps[0]) * 1e-9
    info = json.loads(metadata.get('info', '{}'))
    info = {key: info.get(key) for key in INFO_KEYS + ('amplitude',)}
    info['config_path'] = metadata.get('config_path')
    if len(t) > 1:
        info['reference_rate_hz'] = round(float(1.0 / np.median(np.diff(t))), 6)
    freq = chirp_frequency(t, paired.r[:, 0]) if chirp is not False else None
    if chirp and freq is None:
        raise RecordingError(f'{path}: the reference is not a linear chirp')
    if freq is not None and info['amplitude'] is None:
        info['amplitude'] = float(np.max(np.abs(paired.r[:, 0])))
    models = [text for _, text in sorted(messages.get(model_topic, []),
                                         key=lambda item: item[0])] if model_topic else []
    run = Run(channels, t, paired.r, paired.u, paired.y_model, paired.y, freq, info,
              models=_distinct(models), stamp0_ns=int(stamps[0]))
    return Replay(run, paired, names, recording)


def _distinct(texts):
    """Return the model announcements once each (a late subscriber may get one twice)."""
    seen, out = set(), []
    for text in texts:
        if text not in seen:
            seen.add(text)
            out.append(text)
    return out


def load(path: str | os.PathLike[str], chirp: bool | None = None,
         topics: Mapping[str, str | None] | None = None) -> Run:
    """Return the :class:`~preisach_ff.experiment.run.Run` of :func:`replay`."""
    return replay(path, topics=topics, chirp=chirp).run


def last_diagnostics(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """Return ``{hardware_id: {key: value}}``, each node's last recorded ``/diagnostics``."""
    last: dict[str, dict[str, str]] = {}
    for _, msg in read_messages(path, [DIAGNOSTICS])[1][DIAGNOSTICS]:
        for status in msg.status:
            last[status.hardware_id] = {kv.key: kv.value for kv in status.values}
    return last
