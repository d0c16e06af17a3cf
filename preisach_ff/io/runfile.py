"""
Run files: an offline run recorded as the nodes publish it, and its metadata record.

The topics, types, state layout and stamps are those of
:mod:`preisach_ff.experiment.contract`, so one analysis
(:mod:`preisach_ff.io.run_reader`) serves live and offline runs alike.
"""

import json
import os

from ..experiment import contract, params_file, simulation
from .mcap_writer import McapRecorder

__all__ = ['experiment_metadata', 'write_run']


def experiment_metadata(config_path, info=None):
    """
    Return the ``preisach_ff`` metadata record of a run: its parameters file and keys.

    ``info`` (the experiment keys of metrics.json) defaults to those the file gives.
    """
    with open(config_path) as f:
        text = f.read()
    if info is None:
        info = simulation.run_info(params_file.load_file(config_path))
    return {'config_path': os.path.abspath(config_path), 'config_yaml': text,
            'info': json.dumps(info)}


def write_run(path, run, metadata=None, compression='zstd'):
    """
    Record an offline run as the nodes publish it, so one analysis serves both.

    Each reference sample ``t_k`` gives a ``/reference``, a ``/commands``, a
    ``/compensator/state`` and an ``/output`` message, all stamped (and logged)
    at ``t_k``; ``metadata`` goes into a ``preisach_ff`` metadata record.
    ``rclpy`` is needed here only to serialize the messages.  Returns the path.
    """
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    names = list(run.channels)
    state_names = contract.state_names(names)
    topics = list(contract.TOPICS.values())
    with McapRecorder(path, compression=compression) as recorder:
        for topic in topics:
            recorder.add_channel(topic.recorded, topic.type_name)
        if metadata:
            recorder.add_metadata(contract.METADATA_NAME, metadata)
        for k, t in enumerate(run.t.tolist()):
            stamp_ns = int(round(t * 1e9))
            stamp = contract.set_stamp(JointState().header.stamp, stamp_ns)
            r, u, y_model, y = (a[k].tolist() for a in (run.r, run.u, run.y_model, run.y))
            state = contract.state_values(zip(u, y_model, (a - b for a, b in zip(r, y_model))))
            messages = (JointState(name=names, position=r),
                        Float64MultiArray(data=u),
                        JointState(name=state_names, position=state),
                        JointState(name=names, position=y))
            for topic, msg in zip(topics, messages):
                if hasattr(msg, 'header'):
                    msg.header.stamp = stamp
                recorder.write(topic.recorded, serialize_message(msg), stamp_ns, stamp_ns)
        return recorder.path
