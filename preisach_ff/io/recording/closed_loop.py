"""
A closed-loop run read back: its samples paired by stamp, what is missing, where it came from.

:func:`read_run` (``analyze``, ``demo``, the soak) reads the reference, the
compensator state and the plant output of a recording (:mod:`.storage`), pairs
them by :func:`~preisach_ff.experiment.pairing.pair` and returns the one
:class:`~preisach_ff.experiment.run.Run`, with its
:class:`~preisach_ff.experiment.run.Losses` and its
:class:`~preisach_ff.experiment.run.Source`; :func:`.writing.write_run` writes
one.
"""

import json
import os
from typing import Iterable, Mapping

import numpy as np

from ...core.metrics import chirp_frequency
from ...experiment import contract, schema
from ...experiment.pairing import pair
from ...experiment.run import Run, Source
from ..cdr import decode_string
from .messages import read_messages, read_samples
from .storage import open_bag, RecordingError

__all__ = ['ROLES', 'resolve_topics', 'read_run']

#: The recorded topics of a closed-loop run, by role.
ROLES = ('reference', 'state', 'output')


def _match_role(recording_topics, role):
    """Return the recorded topic of ``role`` (its name, possibly under a namespace)."""
    suffix = contract.TOPICS[role].recorded.strip('/')
    for topic in sorted(recording_topics):
        name = topic.strip('/')
        if name == suffix or name.endswith('/' + suffix):
            return topic
    return contract.TOPICS[role].recorded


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
            else _match_role(recording_topics, role) for role in ROLES}


def _in_order(messages):
    return [sample for _, sample in sorted(messages, key=lambda item: item[0])]


def read_run(path: str | os.PathLike[str], topics: Mapping[str, str | None] | None = None,
             chirp: bool | None = None, reference_timeout: float | None = None) -> Run:
    """
    Read and pair a recorded closed-loop run (``preisach-ff analyze``).

    Parameters
    ----------
    path : str
        A rosbag2 bag directory, or an ``.mcap`` or ``.db3`` file.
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
    Run
        The complete samples, their ``losses`` and their ``source``.

    Raises
    ------
    RecordingError
        When a needed topic is missing (the message lists the topics present),
        or no sample is complete.  A truncated file is read up to its last
        complete message (``source.truncated`` says so).

    """
    bag = open_bag(path)
    present = bag.topics
    names = resolve_topics(present, topics)
    for role in ROLES:
        if not bag.counts.get(names[role]):
            raise RecordingError(f'{path}: {_absent(role, names[role], present)}; it has '
                                 f'{bag.describe()}')
    wanted = list(dict.fromkeys(names.values()))
    bag, messages = read_samples(path, wanted, ('sensor_msgs/msg/JointState',), bag)
    models = _model_announcements(path, present)
    refs, states, outputs = (_in_order(messages[names[role]]) for role in ROLES)
    if reference_timeout is None:
        reference_timeout = schema.defaults('compensator')['reference_timeout']
    channels = refs[0][1]
    try:
        run = pair(refs, states, outputs, channels, gap_ns=reference_timeout * 1e9)
    except ValueError as err:
        raise RecordingError(f'{path}: {err}; topics {names}') from None
    if len(run.t) < 1:
        raise RecordingError(
            f'{path}: no reference has both a compensator state and an output '
            f'({run.losses.missing_commands} of {len(refs)} references lack a state, '
            f'{run.losses.missing_outputs} states lack an output; read {bag.describe()})')
    metadata = bag.metadata.get(contract.METADATA_NAME, {})
    info = json.loads(metadata.get('info', '{}'))
    info = {key: info.get(key) for key in contract.INFO_KEYS + ('amplitude',)}
    info['config_path'] = metadata.get('config_path')
    if metadata.get('model_path'):     # a launch's model:= (recorder experiment_files)
        info['model_path'] = metadata['model_path']
    if len(run.t) > 1:
        info['reference_rate_hz'] = round(float(1.0 / np.median(np.diff(run.t))), 6)
    freq = chirp_frequency(run.t, run.r[:, 0]) if chirp is not False else None
    if chirp and freq is None:
        raise RecordingError(f'{path}: the reference is not a linear chirp')
    if freq is not None and info['amplitude'] is None:
        info['amplitude'] = float(np.max(np.abs(run.r[:, 0])))
    run.frequency, run.info, run.models = freq, info, models
    run.source = Source(os.fspath(path), names, dict(bag.counts), list(bag.skipped),
                        list(bag.truncated))
    return run


#: Who publishes each role's topic, for the message of a run that lacks it.
_PUBLISHERS = {
    'reference': 'the reference generator publishes it',
    'state': 'the compensator publishes it',
    'output': 'the plant simulator or, without one (test_bench --no-plant), the actuator\'s '
              'driver must publish it: sensor_msgs/msg/JointState, stamped with the stamp of '
              'the command it answers',
}


def _absent(role, topic, present):
    """Say that the run recorded no ``topic`` of ``role`` and who should have published it."""
    said = 'no message on' if topic in present else 'no'
    return f'lacks {topic}: the run recorded {said} {topic} ({_PUBLISHERS[role]})'


def _model_announcements(path, present):
    """
    Return the compensator's model announcements in a recording, in order, each once.

    :data:`~preisach_ff.experiment.contract.MODEL_TOPIC` (also under a
    namespace); none when it was not recorded.  A late subscriber of the
    transient-local topic may have recorded one twice.
    """
    suffix = contract.MODEL_TOPIC.recorded.strip('/')
    topic = next((t for t in sorted(present) if t.strip('/') == suffix
                  or t.strip('/').endswith('/' + suffix)), None)
    if topic is None:
        return []
    _, messages = read_messages(path, [topic], {topic: lambda data, general: decode_string(
        data)})
    out: list[str] = []
    for _, text in sorted(messages[topic], key=lambda item: item[0]):
        if text not in out:
            out.append(text)
    return out
