"""
Replay analysis of an MCAP recording of a compensation run (ROS-free).

Reads a recording made by the ``recorder`` node, by ``preisach-ff simulate``, or
by ``ros2 bag record -s mcap`` of the same topics, decodes the CDR messages with
``mcap_ros2`` and rebuilds the run: the reference samples ``(t, r)``, the
compensator state ``u``, ``y*`` (paired with the reference by stamp) and the
plant output ``y`` (the k-th output answers the k-th command).  For a chirp the
frequency axis is recovered from the reference's zero crossings.
"""

import json

import numpy as np

from ..core.metrics import chirp_frequency
from ..experiment.contract import INFO_KEYS, METADATA_NAME, TOPICS, pair, stamp_ns
from ..experiment.simulation import Run
from .reader import open_recording, read_messages, RecordingError

__all__ = ['RecordingError', 'load']


def _resolve(recording_topics, role):
    """Return the recorded topic of ``role`` (its name, possibly under a namespace)."""
    suffix = TOPICS[role].recorded.strip('/')
    for topic in sorted(recording_topics):
        name = topic.strip('/')
        if name == suffix or name.endswith('/' + suffix):
            return topic
    return TOPICS[role].recorded


def load(path, chirp=None):
    """
    Rebuild a :class:`~preisach_ff.experiment.simulation.Run` from a recording.

    Parameters
    ----------
    path : str
        An ``.mcap`` file or a rosbag2 bag directory of ``.mcap`` files.
    chirp : bool, optional
        Force (True) or forbid (False) the chirp frequency axis; default: detect.

    Raises
    ------
    RecordingError
        When a needed topic is missing, the file is truncated, or the streams do
        not pair up.

    """
    roles = ('reference', 'state', 'output')
    present = open_recording(path).topics
    names = [_resolve(present, role) for role in roles]
    recording, messages = read_messages(path, names)
    metadata = recording.metadata.get(METADATA_NAME, {})
    read = recording.describe()
    empty = [name for name in names if not messages[name]]
    if empty:
        raise RecordingError(f'{path}: recording has no messages on {", ".join(empty)}; '
                             f'it has {read}')
    refs, states, outputs = (
        [(stamp_ns(m.header.stamp), list(m.name), list(m.position))
         for _, m in sorted(messages[name], key=lambda item: item[0])]
        for name in names)
    channels = refs[0][1]
    stamps, r, u, y_model, y = pair(refs, states, outputs, channels)
    with_state = len({s for s, _, _ in refs} & {s for s, _, _ in states})
    if not with_state or len(stamps) < with_state:
        raise RecordingError(f'{path}: {with_state} of {len(refs)} references have a '
                             f'compensator state and {len(outputs)} outputs were recorded; '
                             f'cannot pair them (read {read})')
    rows = len(stamps)
    t = (stamps - stamps[0]) * 1e-9
    info = json.loads(metadata.get('info', '{}'))
    info = {key: info.get(key) for key in INFO_KEYS + ('amplitude',)}
    info['config_path'] = metadata.get('config_path')
    if rows > 1:
        info['reference_rate_hz'] = round(float(1.0 / np.median(np.diff(t))), 6)
    freq = chirp_frequency(t, r[:, 0]) if chirp is not False else None
    if chirp and freq is None:
        raise RecordingError(f'{path}: the reference is not a linear chirp')
    if freq is not None and info['amplitude'] is None:
        info['amplitude'] = float(np.max(np.abs(r[:, 0])))
    return Run(channels, t, r, u, y_model, y, freq, info)
