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

from .recording import METADATA_NAME
from .simulation import INFO_KEYS, Run

__all__ = ['RecordingError', 'TOPICS', 'load', 'pair', 'chirp_frequency']

TOPICS = {'reference': 'reference', 'commands': 'commands', 'output': 'output',
          'state': 'compensator/state'}


class RecordingError(ValueError):
    """A recording that cannot be analyzed: says what is missing and what was read."""


def _role(topic):
    name = topic.strip('/')
    for role, suffix in TOPICS.items():
        if name == suffix or name.endswith('/' + suffix):
            return role
    return None


def _read(path):
    """Return ``(messages by role, metadata dict, counts by topic)`` of a recording."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    by_role = {role: [] for role in TOPICS}
    counts, metadata = {}, {}
    try:
        with open(path, 'rb') as f:
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            if reader.get_summary() is None:
                raise RecordingError(f'{path}: recording has no summary section')
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    metadata = dict(record.metadata)
            for _, channel, message, decoded in reader.iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                role = _role(channel.topic)
                if role is not None:
                    by_role[role].append((message.log_time, decoded))
    except OSError as err:
        raise RecordingError(f'cannot read recording {path}: {err}') from None
    except RecordingError:
        raise
    except Exception as err:   # the mcap readers raise several types on truncation
        raise RecordingError(f'{path}: recording is truncated or corrupt ({err}); read '
                             f'{_stream_counts(path)}') from None
    return by_role, metadata, counts


def _stream_counts(path):
    """Count the messages per channel that a streaming reader gets out of a damaged file."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    topics, counts = {}, {}
    try:
        with open(path, 'rb') as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id, '?')
                    counts[topic] = counts.get(topic, 0) + 1
    except Exception:   # stop at the damage; report what came before it
        pass
    return ', '.join(f'{t}: {n}' for t, n in sorted(counts.items())) or 'no messages'


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def pair(refs, states, outputs, channels):
    """
    Pair the messages of a run; return ``(stamps_ns, r, u, y_model, y)``.

    ``refs``, ``states`` and ``outputs`` are ``(stamp_ns, names, positions)`` of
    the reference, the compensator state and the plant output, in order.  A
    reference pairs with the state of its stamp (which carries ``u`` and ``y*``);
    the k-th answered reference takes the k-th output (the output answers the
    command, which has no stamp).  Unanswered references are left out.
    """
    by_stamp = {stamp: dict(zip(names, pos)) for stamp, names, pos in states}
    answered = [(stamp, dict(zip(names, pos))) for stamp, names, pos in refs
                if stamp in by_stamp][:len(outputs)]
    shape = (len(answered), len(channels))
    r, u, y_model, y = np.empty(shape), np.empty(shape), np.empty(shape), np.empty(shape)
    for row, ((stamp, ref), (_, names, pos)) in enumerate(zip(answered, outputs)):
        state, out = by_stamp[stamp], dict(zip(names, pos))
        for j, name in enumerate(channels):
            r[row, j] = ref[name]
            u[row, j] = state[f'{name}/command']
            y_model[row, j] = state[f'{name}/model_output']
            y[row, j] = out[name]
    return np.array([stamp for stamp, _ in answered], dtype=np.int64), r, u, y_model, y


def chirp_frequency(t, r):
    """
    Return the instantaneous frequency of a linear chirp from its zero crossings.

    The crossing times ``t_m`` have phase ``m / 2``; a least-squares fit of
    ``phi(t) = c0 + c1 t + c2 t^2`` gives ``nu(t) = c1 + 2 c2 t``.  Returns
    ``None`` when the reference does not look like a linear chirp (fewer than
    six crossings, a poor fit, or no sweep).
    """
    t, r = np.asarray(t, float), np.asarray(r, float)
    r = r - 0.5 * (r.max() + r.min())
    sign = np.signbit(r)
    k = np.nonzero(sign[1:] != sign[:-1])[0]
    if k.size < 6:
        return None
    crossings = t[k] - r[k] * (t[k + 1] - t[k]) / (r[k + 1] - r[k])
    phase = 0.5 * np.arange(k.size)
    coef = np.polyfit(crossings, phase, 2)
    residual = np.max(np.abs(np.polyval(coef, crossings) - phase))
    freq = np.polyval(np.polyder(coef), t)
    if residual > 0.1 or freq.min() <= 0 or freq.max() < 2 * freq.min():
        return None
    return freq


def load(path, chirp=None):
    """
    Rebuild a :class:`~preisach_ff.simulation.Run` from a recording.

    Parameters
    ----------
    path : str
        The ``.mcap`` file.
    chirp : bool, optional
        Force (True) or forbid (False) the chirp frequency axis; default: detect.

    Raises
    ------
    RecordingError
        When a needed topic is missing, the file is truncated, or the streams do
        not pair up.

    """
    by_role, metadata, counts = _read(path)
    read = ', '.join(f'{t}: {n}' for t, n in sorted(counts.items())) or 'no messages'
    missing = [TOPICS[role] for role in ('reference', 'state', 'output') if not by_role[role]]
    if missing:
        raise RecordingError(f'{path}: recording lacks {", ".join(missing)}; read {read}')
    refs, states, outputs = (
        [(_stamp(m), list(m.name), list(m.position))
         for _, m in sorted(by_role[role], key=lambda item: item[0])]
        for role in ('reference', 'state', 'output'))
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
