"""
An actuator's (command, output) pairs from a recording or a CSV file (ROS-free).

The input of ``preisach-ff identify``.  A recording is an ``.mcap`` file or a
rosbag2 bag directory (:mod:`.reader`); commands are
``std_msgs/Float64MultiArray`` (one value per channel, in the ``channels``
order of the recording's ``preisach_ff`` metadata) or ``sensor_msgs/JointState``;
outputs are ``JointState`` or ``Float64MultiArray``.  Without ``delay`` a
command pairs with the output of its stamp
(:func:`~preisach_ff.experiment.contract.match_stamps`: the plant simulator
stamps its output with the stamp the command carries); when no output carries
a command's stamp, the k-th output answers the k-th command if their counts
agree, else each command at log time ``t`` takes the output interpolated at
``t``.  With ``delay`` every command at log time ``t`` takes the output
interpolated at ``t + delay``.  A CSV file's header names the columns ``u,y``
or ``t,u,y`` (rows in time order), and may name a ``run`` (or ``segment``)
column: a label per row, each change of label starting a run (:func:`read_runs`).
"""

import os
import sys

import numpy as np
from numpy.typing import NDArray

from ..core.identification import IdentificationError
from ..experiment import contract, params_file, schema
from .reader import open_recording, read_messages, RecordingError

__all__ = ['read_pairs', 'read_runs', 'drop_nonfinite', 'finite_rows', 'MAX_NONFINITE',
           'COMMAND_TYPES', 'RUN_COLUMNS']

#: Largest share of NaN/Inf rows that are dropped; more refuse the recording.
MAX_NONFINITE = 0.01

#: Names of a CSV file's run column, in order of preference.
RUN_COLUMNS = ('run', 'segment')
#: Message types read as commands (and, in the other order of preference, as outputs).
COMMAND_TYPES = ('std_msgs/msg/Float64MultiArray', 'sensor_msgs/msg/JointState')
#: One channel's samples: the times (None without), the commands, the outputs.
Samples = NDArray[np.floating]
Pairs = tuple[Samples | None, Samples, Samples]


def read_pairs(path: str | os.PathLike[str],
               command_topic: str = contract.TOPICS['commands'].recorded,
               output_topic: str = contract.TOPICS['output'].recorded,
               channel: str | int | None = None, delay: float | None = None
               ) -> dict[str, Pairs]:
    """
    Return ``{channel: (t or None, u, y)}`` of a recording or CSV file (module docstring).

    ``channel`` is a channel name or element index (default every channel; for a
    CSV file the name of its one channel, default ``actuator``); ``t`` are seconds
    from the first command (None for a CSV file without ``t``).  Raises
    :class:`~preisach_ff.core.identification.IdentificationError` naming what is
    missing or mismatched.
    """
    path = os.fspath(path)
    if os.path.isfile(path) and path.lower().endswith('.csv'):
        return _csv(path, delay, channel)
    return _recording(path, command_topic, output_topic, channel, delay)


def read_runs(path: str | os.PathLike[str], t: Samples | None = None) -> Samples | None:
    """
    Return the run labels of a CSV file's pairs (its ``run``/``segment`` column), or None.

    None for a recording or a CSV file without such a column; ``t`` are the
    times of the pairs (:func:`read_pairs`: with ``delay`` fewer rows, found by
    their time).
    """
    path = os.fspath(path)
    if not (os.path.isfile(path) and path.lower().endswith('.csv')):
        return None
    header, data = _csv_table(path)
    name = next((c for c in RUN_COLUMNS if c in header), None)
    if name is None:
        return None
    runs = data[:, header.index(name)]
    if not np.all(np.isfinite(runs)):
        raise IdentificationError(f'{path}: the {name} column must hold a number in every row')
    if t is not None and len(t) != len(runs):
        runs = runs[np.searchsorted(data[:, header.index('t')], t)]
    return runs


def finite_rows(t: Samples | None, u: Samples, y: Samples) -> NDArray[np.bool_]:
    """Return the mask of the rows whose ``t`` (if any), ``u`` and ``y`` are finite."""
    return np.isfinite(u) & np.isfinite(y) & (np.isfinite(t) if t is not None else True)


def drop_nonfinite(name: str, t: Samples | None, u: Samples, y: Samples,
                   notes: list[str]) -> Pairs:
    """Drop NaN/Inf rows (counted in ``notes``); refuse more than :data:`MAX_NONFINITE`."""
    ok = finite_rows(t, u, y)
    bad = int(len(u) - ok.sum())
    if bad > MAX_NONFINITE * len(u):
        raise IdentificationError(f'{name}: {bad} of {len(u)} rows hold NaN/Inf (more than '
                                  f'{MAX_NONFINITE:.0%}): refusing the recording')
    if bad:
        notes.append(f'dropped {bad} of {len(u)} rows with NaN/Inf')
    return (None if t is None else t[ok]), u[ok], y[ok]


def _csv_table(path):
    """Return ``(header, rows)`` of a CSV file with the columns u and y."""
    with open(path) as f:
        header = [h.strip().lower() for h in f.readline().split(',')]
    if 'u' not in header or 'y' not in header:
        raise IdentificationError(f'{path}: the CSV header must name the columns u,y or '
                                  f't,u,y (got {",".join(header)})')
    data = np.genfromtxt(path, delimiter=',', skip_header=1, ndmin=2)
    if data.size == 0:
        raise IdentificationError(f'{path}: no data rows')
    if data.shape[1] != len(header):
        raise IdentificationError(f'{path}: {data.shape[1]} columns in the rows but '
                                  f'{len(header)} in the header')
    return header, data


def _csv(path, delay, channel):
    header, data = _csv_table(path)
    u, y = data[:, header.index('u')], data[:, header.index('y')]
    if 't' not in header:
        if delay:
            raise IdentificationError(f'{path}: --delay needs a time column t')
        return {channel or 'actuator': (None, u, y)}
    t = data[:, header.index('t')]
    if delay:
        u, y, t = _shift(t, u, t, y, delay)
    return {channel or 'actuator': (t, u, y)}


def _shift(t_u, u, t_y, y, delay):
    """Pair each command at ``t`` with the output interpolated at ``t + delay``."""
    ok = np.isfinite(t_y) & np.isfinite(y)
    t_y, y = t_y[ok], y[ok]
    when = t_u + (delay or 0.0)
    inside = (when >= t_y[0]) & (when <= t_y[-1])
    return u[inside], np.interp(when[inside], t_y, y), t_u[inside]


def _recorded_channels(metadata):
    """Return the channels of the run's parameters file in the metadata record, or None."""
    text = metadata.get(contract.METADATA_NAME, {}).get('config_yaml')
    if not text:
        return None
    try:
        return list(params_file.load_text(text)['reference_generator']['channels'])
    except schema.ConfigError:
        return None


def _columns(messages, names):
    """
    Return ``(log_times_ns, stamps_ns, {name: values})`` of JointState/Float64MultiArray.

    Stamps are the header stamps of JointState and the command stamps of the
    layout labels (:func:`~preisach_ff.experiment.contract.command_stamp_ns`),
    None where a message has none.
    """
    times = np.array([t for t, _ in messages], dtype=np.int64)
    stamps, out = [], {}
    for _, m in messages:
        if hasattr(m, 'name'):
            values = dict(zip(m.name, m.position))
            stamps.append(contract.stamp_ns(m.header.stamp))
        else:
            values = dict(zip(names, m.data))
            stamps.append(contract.command_stamp_ns(m))
        for name in names:
            out.setdefault(name, []).append(values.get(name, np.nan))
    return times, stamps, {k: np.asarray(v, dtype=float) for k, v in out.items()}


def _recording(path, command_topic, output_topic, channel, delay):
    topics = (command_topic, output_topic)
    try:
        recording = open_recording(path)
        for topic, kinds in zip(topics, (COMMAND_TYPES, COMMAND_TYPES[::-1])):
            if topic in recording.topics and recording.topics[topic] not in kinds:
                raise IdentificationError(
                    f'{path}: {topic} is {recording.topics[topic]}, not {" or ".join(kinds)}; '
                    f'it has {recording.describe()}')
        recording, messages = read_messages(path, topics)
    except RecordingError as err:
        raise IdentificationError(str(err)) from None
    for file, reason in recording.truncated:
        print(f'preisach-ff identify: TRUNCATED recording {file}: {reason}; fitting what '
              'it holds', file=sys.stderr)
    commands, outputs = (messages[t] for t in topics)
    if not commands or not outputs:
        raise IdentificationError(f'{path}: no messages on '
                                  f'{command_topic if not commands else output_topic}; '
                                  f'it has {recording.describe()}')
    first = commands[0][1]
    if hasattr(first, 'name'):
        every = list(first.name)
    else:   # element names: the recorded channels, else the output's joint names
        width = len(first.data)
        every = next((names for names in (_recorded_channels(recording.metadata),
                                          list(getattr(outputs[0][1], 'name', [])))
                      if names and len(names) == width), [str(k) for k in range(width)])
    names = every
    if channel is not None:
        channel = str(channel)
        if channel in every:
            names = [channel]
        elif channel.isdigit() and int(channel) < len(every):
            names = [every[int(channel)]]
        else:
            raise IdentificationError(f'{path}: no channel {channel!r}; the commands '
                                      f'have {", ".join(every)}')
    t_u, s_u, u = _columns(commands, every)
    t_y, s_y, y = _columns(outputs, every)
    missing = [n for n in names if np.all(np.isnan(y[n]))]
    if missing:
        raise IdentificationError(f'{path}: {output_topic} has no {", ".join(missing)}; '
                                  f'it has {recording.describe()}')
    by_stamp = contract.match_stamps(s_u, s_y) if delay is None else None
    if by_stamp:
        i, j = (np.fromiter(v, dtype=np.int64, count=len(by_stamp))
                for v in (by_stamp.keys(), by_stamp.values()))
    pairs = {}
    t0 = t_u[0]
    for name in names:
        tu, ty = (t_u - t0) * 1e-9, (t_y - t0) * 1e-9
        if by_stamp:                   # the plant stamps its output with the command's
            pairs[name] = (tu[i], u[name][i], y[name][j])
        elif delay is None and len(commands) == len(outputs):
            pairs[name] = (tu, u[name], y[name])
        else:
            uu, yy, tt = _shift(tu, u[name], ty, y[name], delay)
            pairs[name] = (tt, uu, yy)
    return pairs
