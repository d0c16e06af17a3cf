"""
An actuator's command/output pairs, from a recording or a CSV file: the input of ``identify``.

:func:`read_pairs` returns one :class:`Pairs` per channel -- the times, the
commands ``u``, the outputs ``y`` and, for a CSV file with a ``run`` or
``segment`` column, each pair's run label -- with notes on what was paired
by order, missing or truncated.  A recording is read through :mod:`.storage`
and paired by :func:`~preisach_ff.experiment.pairing.match` (the one policy
of ``analyze`` too); a CSV file is parsed once, labels and all.
:func:`.writing.write_pairs` writes a recording :func:`read_pairs` reads.
"""

from dataclasses import dataclass
import os

import numpy as np
from numpy.typing import NDArray

from ...experiment import contract, params_file, schema
from ...experiment.pairing import match
from .messages import read_samples
from .storage import RecordingError

__all__ = ['COMMAND_TYPES', 'RUN_COLUMNS', 'Pairs', 'read_pairs']

#: Message types read as commands (and, in the other order of preference, as outputs).
COMMAND_TYPES = ('std_msgs/msg/Float64MultiArray', 'sensor_msgs/msg/JointState')

#: Names of a CSV file's run column (a label per row, each change starting a run).
RUN_COLUMNS = ('run', 'segment')


@dataclass
class Pairs:
    """
    One channel's command/output pairs of an open-loop run, in time order.

    ``t`` are seconds from the first command (None for a CSV file without a
    ``t`` column), ``u`` the commands, ``y`` the outputs that answer them;
    ``labels`` the run label of each pair (a CSV file's ``run``/``segment``
    column: each change starts a run), None without such a column.
    """

    t: NDArray[np.floating] | None
    u: NDArray[np.floating]
    y: NDArray[np.floating]
    labels: NDArray[np.floating] | None = None

    def __len__(self) -> int:
        """Return the number of pairs."""
        return len(self.u)

    def select(self, rows: NDArray[np.bool_] | NDArray[np.integer]) -> 'Pairs':
        """Return the pairs of ``rows`` (a mask or indices), labels and all."""
        return Pairs(None if self.t is None else self.t[rows], self.u[rows], self.y[rows],
                     None if self.labels is None else self.labels[rows])


def read_pairs(path: str | os.PathLike[str],
               command_topic: str = contract.TOPICS['commands'].recorded,
               output_topic: str = contract.TOPICS['output'].recorded,
               channel: str | int | None = None, delay: float | None = None
               ) -> tuple[dict[str, Pairs], list[str]]:
    """
    Return ``({channel: Pairs}, notes)``: an actuator's commands and the outputs answering them.

    The input of ``preisach-ff identify``: a recording (commands
    ``std_msgs/Float64MultiArray``, one value per channel in the ``channels``
    order of the recording's ``preisach_ff`` metadata, or ``sensor_msgs/JointState``;
    outputs ``JointState`` or ``Float64MultiArray``) or a CSV file whose header
    names the columns ``u,y`` or ``t,u,y`` (rows in time order; a ``run`` or
    ``segment`` column gives each pair's label).  Without ``delay`` a command
    pairs with its output by :func:`~preisach_ff.experiment.pairing.match` (the
    output of its stamp, else the k-th output with the k-th command); with
    ``delay`` every command at log time ``t`` takes the output interpolated at
    ``t + delay``.  ``channel`` is a channel name or element index (default
    every channel; for a CSV file the name of its one channel, default
    ``actuator``).  ``notes`` say what was paired by order, missing, or
    truncated.  Raises :class:`~.storage.RecordingError` naming what is missing
    or mismatched.
    """
    path = os.fspath(path)
    if os.path.isfile(path) and path.lower().endswith('.csv'):
        return {str(channel) if channel is not None else 'actuator': _csv(path, delay)}, []
    return _recorded(path, command_topic, output_topic, channel, delay)


def _csv(path, delay):
    """Return the :class:`Pairs` of a CSV file, parsed once (labels checked)."""
    try:
        with open(path) as f:
            header = [h.strip().lower() for h in f.readline().split(',')]
        if 'u' not in header or 'y' not in header:
            raise RecordingError(f'{path}: the CSV header must name the columns u,y or '
                                 f't,u,y (got {",".join(header)})')
        data = np.genfromtxt(path, delimiter=',', skip_header=1, ndmin=2)
    except (OSError, ValueError) as err:
        raise RecordingError(f'cannot read {path}: {err}') from None
    if data.size == 0:
        raise RecordingError(f'{path}: no data rows')
    if data.shape[1] != len(header):
        raise RecordingError(f'{path}: {data.shape[1]} columns in the rows but '
                             f'{len(header)} in the header')
    labels = None
    name = next((c for c in RUN_COLUMNS if c in header), None)
    if name is not None:
        labels = data[:, header.index(name)]
        if not np.all(np.isfinite(labels)):
            raise RecordingError(f'{path}: the {name} column must hold a number in every row')
    t = data[:, header.index('t')] if 't' in header else None
    pairs = Pairs(t, data[:, header.index('u')], data[:, header.index('y')], labels)
    if not delay:
        return pairs
    if t is None:
        raise RecordingError(f'{path}: --delay needs a time column t')
    rows, y = _shift(t, t, pairs.y, delay)
    shifted = pairs.select(rows)
    shifted.y = y
    return shifted


def _shift(t_u, t_y, y, delay):
    """Return ``(rows, y at t + delay)``: the commands at ``t`` inside the outputs' times."""
    ok = np.isfinite(t_y) & np.isfinite(y)
    t_y, y = t_y[ok], y[ok]
    when = t_u + (delay or 0.0)
    inside = (when >= t_y[0]) & (when <= t_y[-1])
    return inside, np.interp(when[inside], t_y, y)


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
    """Return ``(log_times_ns, stamps_ns, {name: values})`` of samples (NaN where absent)."""
    times = np.array([t for t, _ in messages], dtype=np.int64)
    stamps, out = [], {name: [] for name in names}
    for _, (stamp, keys, values) in messages:
        row = dict(zip(names if keys is None else keys, values))
        stamps.append(stamp)
        for name in names:
            out[name].append(row.get(name, np.nan))
    return times, stamps, {k: np.asarray(v, dtype=float) for k, v in out.items()}


def _recorded(path, command_topic, output_topic, channel, delay):
    """Return ``({channel: Pairs}, notes)`` of a recording."""
    topics = (command_topic, output_topic)
    bag, messages = read_samples(path, topics, COMMAND_TYPES)
    notes = [f'TRUNCATED recording {file}: {reason}; fitting what it holds'
             for file, reason in bag.truncated]
    commands, outputs = (messages[t] for t in topics)
    first = commands[0][1]
    if first[1] is not None:
        every = list(first[1])
    else:   # element names: the recorded channels, else the output's joint names
        width = len(first[2])
        every = next((names for names in (_recorded_channels(bag.metadata),
                                          outputs[0][1][1])
                      if names and len(names) == width), [str(k) for k in range(width)])
    names = every
    if channel is not None:
        channel = str(channel)
        if channel in every:
            names = [channel]
        elif channel.isdigit() and int(channel) < len(every):
            names = [every[int(channel)]]
        else:
            raise RecordingError(f'{path}: no channel {channel!r}; the commands '
                                 f'have {", ".join(every)}')
    t_u, s_u, u = _columns(commands, every)
    t_y, s_y, y = _columns(outputs, every)
    missing = [n for n in names if np.all(np.isnan(y[n]))]
    if missing:
        raise RecordingError(f'{path}: {output_topic} has no {", ".join(missing)}; '
                             f'it has {bag.describe()}')
    t0 = t_u[0]
    tu, ty = (t_u - t0) * 1e-9, (t_y - t0) * 1e-9
    if delay is not None:
        pairs = {}
        for name in names:
            rows, yy = _shift(tu, ty, y[name], delay)
            pairs[name] = Pairs(tu[rows], u[name][rows], yy)
        return pairs, notes
    found = match(s_u, s_y)
    i, j = found.samples, found.outputs
    if found.order_paired:
        notes.append(f'{found.order_paired} outputs paired by order (their stamps match no '
                     'command)')
    if len(i) < len(commands):
        notes.append(f'{len(commands) - len(i)} of {len(commands)} commands have no output')
    return {name: Pairs(tu[i], u[name][i], y[name][j]) for name in names}, notes
