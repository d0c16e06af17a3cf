"""
Recordings: every rosbag2 bag and ``.mcap`` file read, and the run's MCAP files written.

One concern a module, each name spelled for reading and writing alike:

* :mod:`.storage`: a bag directory or file opened (:func:`open_bag`, a
  :class:`Bag`: any rosbag2 bag, metadata versions 4 to 9, through ``rosbags``'
  storage layer; damaged MCAP files up to their last complete message);
* :mod:`.messages`: its topics decoded (:func:`read_messages`), or refused
  with the reason;
* :mod:`.closed_loop`: a closed-loop run read back (:func:`read_run`: the one
  :class:`~preisach_ff.experiment.run.Run`, with its losses and its source);
* :mod:`.open_loop`: an actuator's command/output pairs (:func:`read_pairs`,
  one :class:`Pairs` per channel, a CSV file's run labels too);
* :mod:`.mcap_writer`: :class:`McapWriter`, the MCAP files of rosbag2's
  ``ros2`` profile with their message definitions and QoS;
* :mod:`.writing`: runs written (:func:`write_run`, :func:`write_pairs`).

Offline use (no ROS process; ``rclpy`` only serializes)::

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from preisach_ff.io.recording import McapWriter

    with McapWriter('run.mcap') as writer:
        writer.add_channel('/reference', 'sensor_msgs/msg/JointState')
        msg = JointState(name=['j0'], position=[0.25])
        msg.header.stamp.sec = 12
        writer.write('/reference', serialize_message(msg), log_time_ns=12_000_000_000)

``publish_time`` defaults to the ``std_msgs/Header`` stamp of the message (if its
type starts with one), otherwise to ``log_time``.  Nothing here imports
``rclpy`` or prints; every failure is a :class:`RecordingError` (or, writing,
``OSError``/``ValueError``) that says what is wrong.
"""

from .closed_loop import read_run, resolve_topics, ROLES
from .mcap_writer import COMPRESSIONS, DefinitionNotFoundError, McapWriter, resolve_output
from .open_loop import COMMAND_TYPES, Pairs, read_pairs, RUN_COLUMNS
from .messages import last_diagnostics, read_messages
from .storage import Bag, open_bag, RecordingError
from .writing import experiment_metadata, write_pairs, write_run

__all__ = ['RecordingError', 'Bag', 'open_bag', 'read_messages', 'last_diagnostics',
           'ROLES', 'resolve_topics', 'read_run', 'COMMAND_TYPES', 'RUN_COLUMNS', 'Pairs',
           'read_pairs', 'COMPRESSIONS', 'DefinitionNotFoundError', 'resolve_output',
           'McapWriter', 'experiment_metadata', 'write_run', 'write_pairs']
