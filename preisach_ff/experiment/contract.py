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

A command carries the stamp of the reference it answers in its layout: one
``MultiArrayDimension`` with ``label`` ``stamp_ns=<integer nanoseconds>``,
``size`` and ``stride`` the number of values (a plain 1-D layout, which
consumers such as ros2_control's ``forward_command_controller`` ignore anyway;
see :func:`command_label`, :func:`command_stamp_ns`).  The plant simulator
stamps its output with that stamp, so reference, state and output of one
sample share a stamp; an output of a command without one is stamped with its
receive time.
Nothing here imports ``rclpy``: messages are duck-typed.
"""

from dataclasses import dataclass
import math
from typing import Any, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.options import (GRID_COLUMNS, GRID_GAPS, GRID_LAST, GRID_LONGEST, GRID_LOST,
                            GRID_PERIOD, GRID_STARTED)

__all__ = ['Topic', 'TOPICS', 'DIAGNOSTICS', 'STATE_FIELDS', 'METADATA_NAME', 'INFO_KEYS',
           'COMMAND_STAMP_PREFIX', 'state_names', 'state_values', 'stamp_ns', 'set_stamp',
           'command_label', 'label_stamp_ns', 'command_stamp_ns', 'StampGrid', 'Pairing',
           'reference_period_ns', 'match_stamps', 'pair']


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


def stamp_ns(stamp: Any) -> int:
    """Return a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp: Any, nanoseconds: int) -> Any:
    """Fill a ``builtin_interfaces/Time`` from integer nanoseconds; return it."""
    stamp.sec, stamp.nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return stamp


def command_label(nanoseconds: int) -> str:
    """Return the layout label of a command answering the reference stamped ``nanoseconds``."""
    return f'{COMMAND_STAMP_PREFIX}{int(nanoseconds)}'


def label_stamp_ns(label: str) -> int | None:
    """Return the stamp (integer ns) in a :func:`command_label`, or None if it has none."""
    if not label.startswith(COMMAND_STAMP_PREFIX):
        return None
    try:
        return int(label[len(COMMAND_STAMP_PREFIX):])
    except ValueError:
        return None


def command_stamp_ns(msg: Any) -> int | None:
    """
    Return the reference stamp (integer ns) a ``Float64MultiArray`` command answers.

    The first ``layout.dim`` label made by :func:`command_label`; None for a
    command without one (e.g. from another publisher).
    """
    for dim in msg.layout.dim:
        stamp = label_stamp_ns(dim.label)
        if stamp is not None:
            return stamp
    return None


@dataclass
class Pairing:
    """
    The samples of a run paired by stamp, and what is missing (see :func:`pair`).

    ``stamps_ns`` and the ``(samples, channels)`` arrays ``r``, ``u``,
    ``y_model``, ``y`` hold the complete samples.  ``missing_references``
    counts the holes in the reference grid (a stamp step of more than 1.5
    periods and at most ``gap_ns``: that many samples never arrived),
    ``missing_commands`` the references without a state, ``missing_outputs``
    the states without an output; ``longest_miss_run`` is the longest run of
    consecutive grid samples lacking any of the three; ``order_paired`` counts
    outputs paired by order because no output stamp matches a reference.
    """

    stamps_ns: np.ndarray
    r: np.ndarray
    u: np.ndarray
    y_model: np.ndarray
    y: np.ndarray
    references: int = 0
    missing_references: int = 0
    missing_commands: int = 0
    missing_outputs: int = 0
    longest_miss_run: int = 0
    order_paired: int = 0

    #: The loss counts, as metrics.json and the summaries report them.
    COUNTS = ('missing_references', 'missing_commands', 'missing_outputs',
              'longest_miss_run', 'order_paired')

    @property
    def missing(self) -> int:
        """Return the number of samples lost anywhere (0 for a complete run)."""
        return self.missing_references + self.missing_commands + self.missing_outputs

    def counts(self) -> dict[str, int]:
        """Return ``{name: count}`` of :attr:`COUNTS` with the reference count."""
        return {'references': self.references,
                **{name: getattr(self, name) for name in self.COUNTS}}


class StampGrid:
    """
    Samples missing from a stream whose stamps lie on a regular grid.

    Parameters
    ----------
    period_ns : int
        Expected period (ns); 0 learns it as the median of the first
        :data:`LEARN` steps of at most ``timeout_ns`` (the samples missing
        meanwhile are counted once it is known).
    timeout_ns : float
        A longer step is a pause of the stream (a gap), not a loss -- unless
        the sample after it arrives more than ``timeout_ns`` late: then it
        waited in this node's queue, which dropped the samples between (a
        keep-last queue overflowing while the node was stalled).

    Notes
    -----
    A step ``d`` of more than 1.5 periods, and at most ``timeout_ns`` or late,
    misses ``round(d / period) - 1`` samples.  Stamps not after the last one
    are ignored.  ``lost`` is the total, ``longest`` the longest run of
    consecutive missing samples, ``gaps`` the pauses.

    """

    LEARN = 16

    def __init__(self, period_ns: int = 0, timeout_ns: float = math.inf) -> None:
        #: The counters as int64 columns ``GRID_*`` (:mod:`preisach_ff.core.options`),
        #: which compiled message kernels update in place.
        self.state = np.zeros(GRID_COLUMNS, dtype=np.int64)
        self.state[GRID_PERIOD] = int(period_ns)
        self.timeout_ns = timeout_ns
        self._learning: list[int] = []

    @property
    def period_ns(self) -> int | None:
        """Return the period (ns), None while it is learned."""
        return int(self.state[GRID_PERIOD]) or None

    @period_ns.setter
    def period_ns(self, value: int | None) -> None:
        self.state[GRID_PERIOD] = value or 0

    @property
    def last_ns(self) -> int | None:
        """Return the last stamp taken (ns), None before the first."""
        return int(self.state[GRID_LAST]) if self.state[GRID_STARTED] else None

    @last_ns.setter
    def last_ns(self, value: int | None) -> None:
        self.state[GRID_STARTED] = value is not None
        self.state[GRID_LAST] = value or 0

    @property
    def lost(self) -> int:
        """Return the samples missing so far."""
        return int(self.state[GRID_LOST])

    @property
    def longest(self) -> int:
        """Return the longest run of consecutive missing samples."""
        return int(self.state[GRID_LONGEST])

    @property
    def gaps(self) -> int:
        """Return the number of pauses of the stream."""
        return int(self.state[GRID_GAPS])

    def observe(self, stamp_ns: int, late_ns: float = 0) -> int:
        """
        Take the next stamp (ns), received ``late_ns`` after it; return the samples missing.

        A pause (see the class notes) counts in :attr:`gaps` and misses none.
        """
        last = self.last_ns
        if last is not None and stamp_ns <= last:
            return 0
        self.last_ns = stamp_ns
        if last is None:
            return 0
        step = stamp_ns - last
        if step > self.timeout_ns and late_ns <= self.timeout_ns:
            self.state[GRID_GAPS] += 1
            return 0
        if self.period_ns is not None:
            return self._count(step)
        self._learning.append(step)
        short = [d for d in self._learning if d <= self.timeout_ns]
        if len(short) < self.LEARN:
            return 0
        steps, self._learning = self._learning, []
        self.period_ns = int(np.median(short))
        return sum(self._count(d) for d in steps)

    def _count(self, step):
        if step <= 1.5 * self.period_ns:
            return 0
        missing = int(round(step / self.period_ns)) - 1
        self.state[GRID_LOST] += missing
        self.state[GRID_LONGEST] = max(self.longest, missing)
        return missing


def reference_period_ns(stamps: ArrayLike) -> int | None:
    """Return the median step of increasing reference stamps (ns), or None below two."""
    steps = np.diff(np.asarray(stamps, dtype=np.int64))
    steps = steps[steps > 0]
    return int(np.median(steps)) if steps.size else None


def match_stamps(stamps: Sequence[int | None], output_stamps: Iterable[int | None]
                 ) -> dict[int, int] | None:
    """
    Pair samples with the outputs of their stamps; return ``{sample index: output index}``.

    ``stamps`` are the samples' stamps (integer ns), ``output_stamps`` those of
    the outputs in receive order; None is no stamp and matches nothing.  A
    sample takes the first output of its stamp (the plant stamps its output with
    the stamp its command carries).  Returns None when no output stamp equals
    any sample's (a plant that stamps its receive time): the caller pairs by
    order then, or not at all.
    """
    first: dict[int, int] = {}
    for j, stamp in enumerate(output_stamps):
        if stamp is not None:
            first.setdefault(stamp, j)
    found = {i: first[stamp] for i, stamp in enumerate(stamps)
             if stamp is not None and stamp in first}
    return found or None


#: One message of a run as :func:`pair` takes it: ``(stamp_ns, names, positions)``.
Sample = tuple[int, Sequence[str], Sequence[float]]


def pair(refs: Iterable[Sample], states: Iterable[Sample], outputs: Iterable[Sample],
         channels: Sequence[str], gap_ns: float | None = None) -> Pairing:
    """
    Pair the messages of a run by stamp; return a :class:`Pairing`.

    ``refs``, ``states`` and ``outputs`` are ``(stamp_ns, names, positions)`` of
    the reference, the compensator state and the plant output in receive order
    (the references are taken in stamp order).  A reference pairs with the state
    and the output of its stamp (the plant stamps its output with the stamp its
    command carries).  When no output stamp matches a reference or a state (a
    plant that stamps the receive time), the outputs fall back to order: the
    k-th output answers the k-th referenced state, so a lost output shows as
    missing at the end.  A stamp step longer than ``gap_ns`` (default: never)
    is a pause of the reference, not a loss.  Raises ValueError when a message
    lacks a channel.
    """
    refs = sorted(refs, key=lambda ref: ref[0])      # the grid is in stamp order
    states = {stamp: dict(zip(names, pos)) for stamp, names, pos in states}
    ref_stamps = [stamp for stamp, _, _ in refs]
    outputs = [(stamp, dict(zip(names, pos))) for stamp, names, pos in outputs]
    known = list(set(ref_stamps) | set(states))
    by_stamp = match_stamps(known, [stamp for stamp, _ in outputs])
    # Outputs on the stamp contract pair by stamp only; otherwise all by order.
    waiting = iter(() if by_stamp else (out for _, out in outputs))
    by_stamp = {known[i]: outputs[j][1] for i, j in (by_stamp or {}).items()}
    grid = StampGrid(reference_period_ns(ref_stamps) or 0,
                     math.inf if gap_ns is None else gap_ns)
    empty = np.empty(0)          # the arrays are filled in below
    rows, result = [], Pairing(empty, empty, empty, empty, empty, references=len(refs))
    run = 0
    for stamp, names, pos in refs:
        lost = grid.observe(stamp)
        if lost:
            result.missing_references += lost
            run += lost
            result.longest_miss_run = max(result.longest_miss_run, run)
        state = states.get(stamp)
        out = by_stamp.get(stamp)
        if state is not None and out is None:
            out = next(waiting, None)
            result.order_paired += out is not None
        if state is None:
            result.missing_commands += 1
        elif out is None:
            result.missing_outputs += 1
        else:
            rows.append((stamp, dict(zip(names, pos)), state, out))
            run = 0
            continue
        run += 1
        result.longest_miss_run = max(result.longest_miss_run, run)
    shape = (len(rows), len(channels))
    result.r, result.u, result.y_model, result.y = (np.empty(shape) for _ in range(4))
    for row, (stamp, ref, state, out) in enumerate(rows):
        try:
            for j, name in enumerate(channels):
                result.r[row, j] = ref[name]
                result.u[row, j] = state[f'{name}/command']
                result.y_model[row, j] = state[f'{name}/model_output']
                result.y[row, j] = out[name]
        except KeyError as err:
            raise ValueError(f'the sample stamped {stamp} ns has no value {err} (channels '
                             f'{list(channels)}; state {list(state)}; output {list(out)})'
                             ) from None
    result.stamps_ns = np.array([row[0] for row in rows], dtype=np.int64)
    return result
