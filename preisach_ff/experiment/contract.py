"""
The run contract: topics, message types, state layout, stamps and metadata (Fig. 1).

Every producer and consumer of a compensation run -- the nodes, the recorder,
``simulate``'s recording, ``analyze`` and the demo -- takes the names from here:

=============  ======================  =================================  ==============
role           node-relative name      recorded as                        type
=============  ======================  =================================  ==============
reference      ``reference``           ``/reference``                     JointState
commands       ``commands``            ``/commands``                      Float64MultiArray
state          ``~/state``             ``/compensator/state``             JointState
output         ``output``              ``/output``                        JointState
=============  ======================  =================================  ==============

The state message of a command carries, per channel in order, the names
``<channel>/command``, ``<channel>/model_output`` and ``<channel>/error`` with
``u``, ``y* = H[u]`` and ``e = r - y*``, stamped with the reference's stamp.
Stamps are integer nanoseconds everywhere (``builtin_interfaces/Time``).
Nothing here imports ``rclpy``: messages are duck-typed.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ['Topic', 'TOPICS', 'DIAGNOSTICS', 'STATE_FIELDS', 'METADATA_NAME', 'INFO_KEYS',
           'state_names', 'state_values', 'stamp_ns', 'set_stamp', 'pair']


@dataclass(frozen=True)
class Topic:
    """One topic of a run: its role, node-relative name, recorded name and type."""

    role: str
    name: str
    recorded: str
    type_name: str


#: The topics of a run by role, in the order a sample produces them.
TOPICS = {t.role: t for t in (
    Topic('reference', 'reference', '/reference', 'sensor_msgs/msg/JointState'),
    Topic('commands', 'commands', '/commands', 'std_msgs/msg/Float64MultiArray'),
    Topic('state', '~/state', '/compensator/state', 'sensor_msgs/msg/JointState'),
    Topic('output', 'output', '/output', 'sensor_msgs/msg/JointState'),
)}

#: Where every node publishes its ``diagnostic_msgs/DiagnosticArray``.
DIAGNOSTICS = '/diagnostics'

#: The per-channel fields of the state message, in order.
STATE_FIELDS = ('command', 'model_output', 'error')

#: Name of the MCAP metadata record that holds a run's parameters file and keys.
METADATA_NAME = 'preisach_ff'

#: Experiment keys of metrics.json (and of the metadata record's ``info``).
INFO_KEYS = ('density', 'mode', 'method', 'gain', 'mesh', 'max_step', 'reference_rate_hz')


def state_names(channels):
    """Return the ``name[]`` of a state message for ``channels``."""
    return [f'{name}/{field}' for name in channels for field in STATE_FIELDS]


def state_values(triples):
    """Return the ``position[]`` of a state message from ``(u, y*, e)`` per channel."""
    return [v for triple in triples for v in triple]


def stamp_ns(stamp):
    """Return a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, nanoseconds):
    """Fill a ``builtin_interfaces/Time`` from integer nanoseconds; return it."""
    stamp.sec, stamp.nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return stamp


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
