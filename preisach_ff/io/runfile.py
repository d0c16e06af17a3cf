"""
Run files: an offline run recorded as the nodes publish it, and its metadata record.

The topics, types, state layout and stamps are those of
:mod:`preisach_ff.experiment.contract`, the messages the CDR bytes the nodes
publish (:mod:`preisach_ff.io.cdr`: commands carry the ``stamp_ns=`` layout
label), the schemas the installed ``.msg`` definitions
(:mod:`preisach_ff.io.mcap_writer`), so one analysis
(:mod:`preisach_ff.io.run_reader`, ``preisach-ff identify``) serves live and
offline runs alike.  Nothing here imports ``rclpy`` or builds a model.
"""

import json
import os
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..experiment import contract, params_file
from ..experiment.run import Run, run_info
from .cdr import encode_commands, encode_string, JointStateCodec
from .mcap_writer import McapRecorder

__all__ = ['experiment_metadata', 'write_run', 'write_open_loop']


def experiment_metadata(config_path: str | os.PathLike[str], info: Mapping[str, Any] | None = None
                        ) -> dict[str, str]:
    """
    Return the ``preisach_ff`` metadata record of a run: its parameters file and keys.

    ``info`` (the experiment keys of metrics.json) defaults to those the file gives.
    """
    with open(config_path) as f:
        text = f.read()
    if info is None:
        info = run_info(params_file.load_file(config_path))
    return {'config_path': os.path.abspath(config_path), 'config_yaml': text,
            'info': json.dumps(info)}


def write_run(path: str | os.PathLike[str], run: Run, metadata: Mapping[str, Any] | None = None,
              compression: str = 'zstd') -> str:
    """
    Record an offline closed-loop run (a :class:`~preisach_ff.experiment.run.Run`).

    Each reference sample ``t_k`` gives a ``/reference``, a ``/commands``, a
    ``/compensator/state`` and an ``/output`` message, all stamped (and logged)
    at ``t_k``; ``metadata`` goes into a ``preisach_ff`` metadata record.
    Returns the path.
    """
    names = list(run.channels)
    joints = JointStateCodec(names)
    state = JointStateCodec(contract.state_names(names))

    def messages(k, stamp):
        r, u, y_model = run.r[k], run.u[k], run.y_model[k]
        return (joints.encode(stamp, r), encode_commands(stamp, u),
                state.encode(stamp, contract.state_values(u, y_model, r - y_model)),
                joints.encode(stamp, run.y[k]))
    models = [(json.loads(text)['since_ns'], text) for text in run.models]
    return _write(path, ('reference', 'commands', 'state', 'output'), run.t, messages,
                  metadata, compression, models)


def write_open_loop(path: str | os.PathLike[str], channels: Sequence[str], t: ArrayLike,
                    u: NDArray[np.floating], y: NDArray[np.floating],
                    metadata: Mapping[str, Any] | None = None, compression: str = 'zstd'
                    ) -> str:
    """
    Record an offline open-loop run (:func:`~preisach_ff.experiment.simulation.open_loop`).

    Each sample ``t_k`` gives a ``/commands`` (``u[k]``) and an ``/output``
    (``y[k]``) message, stamped (and logged) at ``t_k``, as
    ``launch/identify.launch.py`` records them.  Returns the path.
    """
    joints = JointStateCodec(channels)

    def messages(k, stamp):
        return encode_commands(stamp, u[k]), joints.encode(stamp, y[k])
    return _write(path, ('commands', 'output'), t, messages, metadata, compression)


def _write(path, roles, t, messages, metadata, compression, models=()):
    """
    Write ``messages(k, stamp_ns)`` (CDR bytes of the ``roles``) for every sample time.

    ``models`` are ``(since_ns, text)`` model announcements
    (:func:`~preisach_ff.experiment.contract.model_event`), each written on
    :data:`~preisach_ff.experiment.contract.MODEL_TOPIC` right after the sample
    stamped ``since_ns`` (the first before any sample), as the compensator
    publishes them.
    """
    topics = [contract.TOPICS[role] for role in roles]
    pending = sorted(((-1 if since is None else since), text) for since, text in models)
    model = contract.MODEL_TOPIC.recorded
    with McapRecorder(path, compression=compression) as recorder:
        for topic in topics:
            recorder.add_channel(topic.recorded, topic.type_name)
        if pending:
            recorder.add_channel(model, contract.MODEL_TOPIC.type_name)
        if metadata:
            recorder.add_metadata(contract.METADATA_NAME, metadata)
        for k, seconds in enumerate(t.tolist()):
            stamp = int(round(seconds * 1e9))
            while pending and pending[0][0] < stamp:
                recorder.write(model, encode_string(pending.pop(0)[1]), max(stamp - 1, 0),
                               max(stamp - 1, 0))
            for topic, data in zip(topics, messages(k, stamp)):
                recorder.write(topic.recorded, data, stamp, stamp)
        for _, text in pending:
            recorder.write(model, encode_string(text), stamp, stamp)
        return recorder.path
