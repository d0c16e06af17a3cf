"""
Runs written as the nodes record them: a closed-loop run and an open-loop run, one MCAP file each.

:func:`write_run` records an offline closed-loop
:class:`~preisach_ff.experiment.run.Run` (``simulate``), :func:`write_pairs` an
open-loop one (``simulate`` with ``publish_as: command``), each message
encoded by the nodes' own codec (:mod:`preisach_ff.io.cdr`, no ``rclpy``) and
stored by :class:`.mcap_writer.McapWriter` through
:func:`~preisach_ff.experiment.params_file.write_atomic`, the package's one
atomic write: a reader sees the complete file or none.  :func:`.closed_loop.read_run`
and :func:`.open_loop.read_pairs` read them back.
"""

import json
import os
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...experiment import contract, params_file
from ...experiment.run import Run, run_info
from ..cdr import encode_commands, encode_string, JointStateCodec
from .mcap_writer import McapWriter

__all__ = ['experiment_metadata', 'write_run', 'write_pairs']


def experiment_metadata(config_path: str | os.PathLike[str], info: Mapping[str, Any] | None = None
                        ) -> dict[str, str]:
    """
    Return the ``preisach_ff`` metadata record of a run: its parameters file and keys.

    ``info`` (the experiment keys of metrics.json) defaults to those the file gives.
    """
    with open(config_path) as f:
        text = f.read()
    if info is None:
        info = run_info(params_file.load_config(config_path))
    return {'config_path': os.path.abspath(config_path), 'config_yaml': text,
            'info': json.dumps(info)}


def write_run(path: str | os.PathLike[str], run: Run,
              metadata: Mapping[str, Any] | None = None, compression: str = 'zstd') -> str:
    """
    Record an offline closed-loop run (a :class:`~preisach_ff.experiment.run.Run`).

    Each reference sample ``t_k`` gives a ``/reference``, a ``/commands``, a
    ``/compensator/state`` and an ``/output`` message as the nodes publish them,
    all stamped (and logged) at ``t_k``; ``metadata`` goes into a ``preisach_ff``
    metadata record; a run with live model swaps (``run.models``) also gets the
    model announcements on ``/compensator/model``.  Written atomically
    (:func:`~preisach_ff.experiment.params_file.write_atomic`).  Returns the path.
    """
    names = list(run.channels)
    joints = JointStateCodec(names)
    state = JointStateCodec(contract.state_names(names))

    def messages(k, stamp):
        r, u, y_model = run.r[k], run.u[k], run.y_model[k]
        return (joints.encode(stamp, r), encode_commands(stamp, u),
                state.encode(stamp, contract.state_values(u, y_model, r - y_model)),
                joints.encode(stamp, run.y[k]))
    # the announcements only with a swap: a run of one model records as it always did
    models = [(json.loads(text)['since_ns'], text) for text in run.models] \
        if len(run.models) > 1 else []
    return _write(path, ('reference', 'commands', 'state', 'output'), run.t, messages,
                  metadata, compression, models)


def write_pairs(path: str | os.PathLike[str], channels: Sequence[str], t: ArrayLike,
                u: NDArray[np.floating], y: NDArray[np.floating],
                metadata: Mapping[str, Any] | None = None, compression: str = 'zstd') -> str:
    """
    Record an offline open-loop run (:func:`~preisach_ff.experiment.simulation.open_loop`).

    Each sample ``t_k`` gives a ``/commands`` (``u[k]``) and an ``/output``
    (``y[k]``) message, stamped (and logged) at ``t_k``, as
    ``launch/identify.launch.py`` records them (:func:`.open_loop.read_pairs`
    reads them back).  Returns the path.
    """
    joints = JointStateCodec(channels)

    def messages(k, stamp):
        return encode_commands(stamp, u[k]), joints.encode(stamp, y[k])
    return _write(path, ('commands', 'output'), np.asarray(t), messages, metadata, compression)


def _write(path, roles, t, messages, metadata, compression, models=()):
    """
    Write ``messages(k, stamp_ns)`` (CDR bytes of the ``roles``) for every sample time.

    ``models`` are ``(since_ns, text)`` model announcements
    (:func:`~preisach_ff.experiment.contract.model_event`), each written on
    :data:`~preisach_ff.experiment.contract.MODEL_TOPIC` right after the sample
    stamped ``since_ns`` (the first before any sample), as the compensator
    publishes them.
    """
    pending = sorted(((-1 if since is None else since), text) for since, text in models)
    model = contract.MODEL_TOPIC.recorded
    topics = [contract.TOPICS[role] for role in roles]

    def write(stream):
        with McapWriter(stream, compression=compression) as writer:
            for topic in topics:
                writer.add_channel(topic.recorded, topic.type_name)
            if pending:
                writer.add_channel(model, contract.MODEL_TOPIC.type_name)
            if metadata:
                writer.add_metadata(contract.METADATA_NAME, metadata)
            stamp = 0
            for k, seconds in enumerate(t.tolist()):
                stamp = int(round(seconds * 1e9))
                while pending and pending[0][0] < stamp:
                    at = max(stamp - 1, 0)
                    writer.write(model, encode_string(pending.pop(0)[1]), at, at)
                for topic, data in zip(topics, messages(k, stamp)):
                    writer.write(topic.recorded, data, stamp, stamp)
            for _, text in pending:
                writer.write(model, encode_string(text), stamp, stamp)
    params_file.write_atomic(path, write, binary=True)
    return os.fspath(path)
