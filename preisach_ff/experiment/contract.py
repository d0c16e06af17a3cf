"""
The run contract: the names of topics, message types, the state layout and metadata (Fig. 1).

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

A command carries the stamp of the reference it answers in its layout: one
``MultiArrayDimension`` with ``label`` ``stamp_ns=<integer nanoseconds>``,
``size`` and ``stride`` the number of values (a plain 1-D layout, which
consumers such as ros2_control's ``forward_command_controller`` ignore anyway;
see :func:`preisach_ff.io.cdr.command_label`).  The plant simulator stamps its
output with that stamp, so reference, state and output of one sample share a
stamp; an output of a command without one is stamped with its receive time.
The stamps are read and written by :mod:`preisach_ff.io.cdr`, samples paired
and losses counted by :mod:`preisach_ff.experiment.pairing`.  Names only:
nothing here reads a message.
"""

from dataclasses import dataclass
import json
from typing import Any, Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['Topic', 'TOPICS', 'DIAGNOSTICS', 'MODEL_TOPIC', 'model_event', 'STATE_FIELDS',
           'METADATA_NAME', 'NAMES_METADATA', 'INFO_KEYS', 'COMMAND_STAMP_PREFIX',
           'state_names', 'state_values']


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

#: The compensator's model announcements (``std_msgs/String``, JSON, transient local):
#: node-relative name, recorded name, type.  One at start and one per live swap (see
#: :func:`model_event`), so a recording shows when which model took over.
MODEL_TOPIC = Topic('model', '~/model', '/compensator/model', 'std_msgs/msg/String')


def model_event(swaps: int, since_ns: int | None, models: Mapping[str, Mapping[str, Any]]
                ) -> str:
    """
    Return the JSON text of a model announcement.

    ``swaps`` counts the live swaps so far (0: the model of the start);
    ``since_ns`` is the stamp of the last reference answered with the previous
    model (None: before any), so the new model answers every reference stamped
    after it; ``models`` gives per channel the ``digest`` and the model keys.
    """
    return json.dumps({'swaps': int(swaps), 'since_ns': since_ns,
                       'channels': {k: dict(v) for k, v in models.items()}}, sort_keys=True)


#: The per-channel fields of the state message, in order.
STATE_FIELDS = ('command', 'model_output', 'error')

#: Name of the MCAP metadata record that holds a run's parameters file and keys.
METADATA_NAME = 'preisach_ff'

#: Name of the MCAP metadata record of a recorder with ``names: first``: ``{topic:
#: 'first'}`` for each JointState topic whose messages after its first have an empty
#: ``name[]`` and the first's names (``io.cdr.NamesOnce``).
NAMES_METADATA = 'preisach_ff_names'

#: Prefix of the command layout label that carries the answered reference's stamp.
COMMAND_STAMP_PREFIX = 'stamp_ns='

#: Experiment keys of metrics.json (and of the metadata record's ``info``).
INFO_KEYS = ('density', 'mode', 'method', 'gain', 'mesh', 'max_step', 'reference_rate_hz')


def state_names(channels: Iterable[str]) -> list[str]:
    """Return the ``name[]`` of a state message for ``channels``."""
    return [f'{name}/{field}' for name in channels for field in STATE_FIELDS]


def state_values(u: ArrayLike, y_model: ArrayLike, error: ArrayLike) -> NDArray[np.floating]:
    """Return the ``position[]`` of a state message from ``u``, ``y*``, ``e`` per channel."""
    return np.column_stack([u, y_model, error]).ravel()
