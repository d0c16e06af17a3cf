"""
The loop nodes' per-message work: received CDR bytes to the bytes they publish, one call.

At 1 kHz a node's own Python per message costs as much as rclpy and the middleware
spend on its traffic (``scripts/benchmark_rclpy_floor.py``).  For the common message
-- the layout the loop's own nodes publish, its stamp the next on the grid -- one
compiled call (:func:`preisach_ff.core.kernels.compensator_message`,
:func:`~preisach_ff.core.kernels.plant_message`) checks it, counts its lateness,
moves the stamp grid, advances every channel and writes the outgoing messages into
buffers preallocated here; the node's callback then only publishes them.  Any other
message (another layout, a stamp that misses samples or pauses, before the time
base, the period still learned, non-finite values, a stamp not after the last one)
changes nothing there and goes the node's general way, which counts and refuses as
before; both ways share the counters (the grid's and histogram's arrays, the
saturation counts, the first and last stamps in each step's ``ctl`` array).  A
model swap (``Bank.swap``) rejoins the bank's model arrays: the node then calls the
step's ``rebind``; a swap's transfer offset is in the bank's rows, which both ways
advance with the same :func:`~preisach_ff.core.kernels.update`.

``test/test_loop_step.py`` checks every outgoing byte and counter against the general
way (:mod:`preisach_ff.io.cdr` and the nodes' Python checks) for random messages,
malformed, non-finite and out-of-order ones among them.
"""

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core import kernels
from ..core.kernels import (CTL_COLUMNS, CTL_COMMAND_SIZE, CTL_DECIMATION, CTL_FIRST,
                            CTL_HAS_FIRST, CTL_HAS_LAST, CTL_LAST)
from ..experiment.contract import COMMAND_STAMP_PREFIX

__all__ = ['CompensatorStep', 'PlantStep']

_PREFIX = np.frombuffer(COMMAND_STAMP_PREFIX.encode(), dtype=np.uint8)


def _buffer(data: bytes) -> NDArray[np.uint8]:
    """Return a writable uint8 array holding ``data``."""
    return np.frombuffer(bytearray(data), dtype=np.uint8)


class _Stamps:
    """The first and last stamp (ns, or None) in ``ctl``, shared with the kernels."""

    def __init__(self, grid: Any, late: Any) -> None:
        #: int64 columns ``CTL_*`` of :mod:`preisach_ff.core.kernels`.
        self.ctl = np.zeros(CTL_COLUMNS, dtype=np.int64)
        self._counters = (grid.state, late.bins, late.sums, late.LOW_S,
                          float(late.BINS_PER_DECADE))
        self.timeout_ns = grid.timeout_ns
        self._buffers: tuple[Any, ...] = ()
        self._tail: tuple[Any, ...] = ()

    def rebind(self, bank: Any) -> None:
        """Take ``bank``'s arrays afresh: after a model swap (``Bank.swap`` rejoins them)."""
        self._tail = self._counters + bank.kernel_arrays() + self._buffers

    def _get(self, value: int, flag: int) -> int | None:
        return int(self.ctl[value]) if self.ctl[flag] else None

    def _set(self, value: int, flag: int, stamp: int | None) -> None:
        self.ctl[flag] = stamp is not None
        self.ctl[value] = stamp or 0

    @property
    def first_ns(self) -> int | None:
        """Return the time base: the first stamp accepted (ns), None before."""
        return self._get(CTL_FIRST, CTL_HAS_FIRST)

    @first_ns.setter
    def first_ns(self, stamp: int | None) -> None:
        self._set(CTL_FIRST, CTL_HAS_FIRST, stamp)


class CompensatorStep(_Stamps):
    """
    A compensator bank's reference bytes to its command and state bytes.

    Parameters
    ----------
    bank : CompensatorBank
        The channels (their arrays are advanced in place).
    codec, state_codec : JointStateCodec
        The reference's and the state message's layouts.
    grid : StampGrid
        The references' stamp grid (its array is moved in place).
    late : Histogram
        Lateness of the references (its arrays are added to).
    saturation : numpy.ndarray
        int64 count per channel of commands at a limit.
    state_decimation : int
        The state goes with every this many-th sample of the stamp grid, from the
        first (:func:`~preisach_ff.core.kernels.state_due`).

    """

    def __init__(self, bank: Any, codec: Any, state_codec: Any, grid: Any, late: Any,
                 saturation: NDArray[np.int64], state_decimation: int = 1) -> None:
        super().__init__(grid, late)
        self.ctl[CTL_DECIMATION] = state_decimation
        n = len(codec.names)
        expect, mask = codec.template()
        digits = len(str(2 ** 63))
        self._command = np.zeros(16 + len(_PREFIX) + digits + 24 + 8 * n, dtype=np.uint8)
        self._state = _buffer(state_codec.encode(0, [0.0] * len(state_codec.names)))
        self._head = (expect, mask, self.ctl)
        self._buffers = (np.zeros(n), saturation, _PREFIX, self._command, self._state)
        self.rebind(bank)
        self._grid = grid

    @property
    def last_ns(self) -> int | None:
        """Return the last stamp accepted (ns), None before the first (and after a reset)."""
        return self._get(CTL_LAST, CTL_HAS_LAST)

    @last_ns.setter
    def last_ns(self, stamp: int | None) -> None:
        self._set(CTL_LAST, CTL_HAS_LAST, stamp)

    def __call__(self, data: bytes, now_ns: int) -> int:
        """
        Take a reference's bytes received at ``now_ns``; return a ``kernels.MSG_*`` status.

        :data:`~preisach_ff.core.kernels.MSG_GENERAL`: nothing changed, take it the
        general way.
        """
        return kernels.compensator_message(np.frombuffer(data, dtype=np.uint8), now_ns,
                                           *self._head, self.timeout_ns, *self._tail)

    def state_due(self, stamp_ns: int) -> bool:
        """Return whether the state of a reference answered the general way goes too."""
        return bool(kernels.state_due(int(self.ctl[CTL_DECIMATION]), stamp_ns,
                                      self.first_ns, self._grid.period_ns or 0))

    def command(self) -> bytes:
        """Return the bytes of the command written by the last call."""
        return self._command[:self.ctl[CTL_COMMAND_SIZE]].tobytes()

    def state(self) -> bytes:
        """Return the bytes of the state message written by the last call."""
        return self._state.tobytes()


class PlantStep(_Stamps):
    """
    A plant bank's command bytes to its output bytes (noise-free plants).

    Parameters as :class:`CompensatorStep`'s: ``plants`` (a ``PlantBank``), ``codec``
    (the output's layout), ``grid`` (the commands' stamp grid), ``late``.
    """

    def __init__(self, plants: Any, codec: Any, grid: Any, late: Any) -> None:
        super().__init__(grid, late)
        n = len(codec.names)
        self._output = _buffer(codec.encode(0, [0.0] * n))
        self._head = (_PREFIX, self.ctl)
        self._buffers = (np.zeros(n), np.zeros(n), self._output)
        self.rebind(plants)

    def __call__(self, data: bytes, now_ns: int) -> int:
        """Take a command's bytes received at ``now_ns``; return a ``kernels.MSG_*`` status."""
        return kernels.plant_message(np.frombuffer(data, dtype=np.uint8), now_ns, *self._head,
                                     self.timeout_ns, *self._tail)

    def output(self) -> bytes:
        """Return the bytes of the output written by the last call."""
        return self._output.tobytes()
