"""
Banks of channels: every channel's arrays stacked, advanced in one compiled call.

A channel (a :class:`~.compensator.Compensator`, a :class:`~.plant.Plant`) is a
:class:`Channel`: a Preisach model and a view on row ``k`` of per-channel arrays of
:mod:`.kernels` (its settings and state), its own one-row arrays until it joins a
:class:`Bank`.  The bank moves the models' memories into one set of channel arrays
(:func:`~.preisach.join`), stacks the channels' rows and makes every channel a view
on its row, so that one compiled call advances every channel.

A bank's snapshot is the memory of every channel as one JSON-serializable dict; it
is restored all channels or none: every channel's state is checked by its own
``check_snapshot`` before any is applied.
"""

from abc import ABC, abstractmethod
from typing import Any, Generic, Iterable, Mapping, TypeVar

import numpy as np

from .preisach import join, PreisachModel

__all__ = ['BANK_FORMAT', 'Channel', 'Bank']

#: Format number of a bank snapshot.
BANK_FORMAT = 1


class Channel(ABC):
    """
    One channel: ``model`` and row ``k`` of its per-channel arrays ``rows``.

    A subclass passes its own one-row arrays (e.g.
    :func:`~.kernels.compensator_arrays` of 1) and reads them in ``_bind``;
    it provides ``reset``, ``snapshot``, ``check_snapshot`` (the parsed state, or
    ``ValueError``) and ``restore_checked`` (apply a parsed state).
    """

    def __init__(self, model: PreisachModel, rows: Iterable[np.ndarray]) -> None:
        self.model = model
        self._bind(tuple(rows), 0)

    def _bind(self, rows, k):
        """Become the view on row ``k`` of ``rows`` (its own arrays, or its bank's)."""
        self._rows, self._k = rows, k

    @abstractmethod
    def reset(self) -> None:
        """Restore the channel's initial state."""

    @abstractmethod
    def snapshot(self) -> dict[str, Any]:
        """Return the channel's state as a JSON-serializable dict."""

    @abstractmethod
    def check_snapshot(self, state: Mapping[str, Any]) -> Any:
        """Return the parsed state of a :meth:`snapshot`; ``ValueError`` if it does not fit."""

    @abstractmethod
    def restore_checked(self, parsed: Any) -> None:
        """Apply a state that :meth:`check_snapshot` returned (no checks)."""

    def restore(self, state: Mapping[str, Any]) -> None:
        """Restore a ``snapshot()``; ``ValueError`` (and no change) if it does not fit."""
        self.restore_checked(self.check_snapshot(state))

    def check_swap(self, model: PreisachModel, **options: Any) -> Any:
        """
        Check a swap to ``model`` (a fresh one, not in a bank); return the plan.

        ``model`` takes over this channel's memory
        (:meth:`~.preisach.PreisachModel.take_memory`); raises ``ValueError`` with
        the reason when the channel cannot run it.  A subclass adds its checks.
        """
        if not isinstance(model, PreisachModel):
            raise TypeError('model must be a PreisachModel')
        initial = model.snapshot()
        return {'initial': initial, 'output': model.take_memory(self.model)}

    @abstractmethod
    def apply_swap(self, plan: Any) -> None:
        """Take the new model (already ``self.model``, bound to the bank) with ``plan``."""


#: The channel type of a bank.
C = TypeVar('C', bound=Channel)


class Bank(Generic[C]):
    """
    Independent channels (name -> :class:`Channel`, in order) sharing stacked arrays.

    ``kind`` names the channels in errors (``compensator``, ``plant``).
    """

    def __init__(self, kind: str, channels: Mapping[str, C]) -> None:
        self.channels = dict(channels)
        if not self.channels:
            raise ValueError(f'a {kind} bank needs at least one channel')
        members = list(self.channels.values())
        self._arrays = join(c.model for c in members)
        self._rows = tuple(np.array([c._rows[i][c._k] for c in members])
                           for i in range(len(members[0]._rows)))
        for k, channel in enumerate(members):
            channel._bind(self._rows, k)
        self._names = list(self.channels)

    @property
    def names(self) -> list[str]:
        """Channel names in order."""
        return list(self._names)

    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """Return the channel arrays ``(G, info, cur, stk, rev)`` and the stacked rows."""
        return self._arrays + self._rows

    def swap(self, models: Mapping[str, PreisachModel],
             settings: Mapping[str, Mapping[str, Any]] | None = None, **options: Any) -> None:
        """
        Swap channels' models while they run, the memory carried over; all or none.

        ``models`` maps channel names to fresh models (another density, mesh,
        mode, reversible part or ranges); each takes over its channel's memory
        (the dominant input extrema).  Every swap is checked
        (:meth:`Channel.check_swap`, ``options`` and the channel's ``settings``
        passed on) before any is applied; ``ValueError`` names the channel and the reason, and then
        nothing changed.
        """
        plans = {}
        for name, model in models.items():
            if name not in self.channels:
                raise ValueError(f'no channel {name!r} (channels are {self._names})')
            try:
                own = dict(options, **(settings or {}).get(name, {}))
                plans[name] = self.channels[name].check_swap(model, **own)
            except ValueError as err:
                raise ValueError(f'channel {name!r}: {err}') from None
        if not plans:
            return
        for name in plans:
            self.channels[name].model = models[name]
        self._arrays = join(c.model for c in self.channels.values())
        for name, plan in plans.items():
            self.channels[name].apply_swap(plan)

    def reset(self) -> None:
        """Reset every channel."""
        for channel in self.channels.values():
            channel.reset()

    def snapshot(self) -> dict[str, Any]:
        """
        Every channel's state as a JSON-serializable dict.

        ``{'format': 1, 'channels': [names], 'states': {name: channel.snapshot()}}``.
        """
        return {'format': BANK_FORMAT, 'channels': list(self.channels),
                'states': {name: c.snapshot() for name, c in self.channels.items()}}

    def restore(self, state: Mapping[str, Any]) -> None:
        """
        Restore a :meth:`snapshot`, all channels or none.

        Raises ``ValueError`` naming the reason (not a snapshot of this kind of
        bank, another format, other channel names, or a channel's own reason:
        another mesh, mode or density digest) and then changes nothing.
        """
        kind = type(self).__name__
        try:
            fmt, names, states = state['format'], list(state['channels']), state['states']
        except (KeyError, TypeError) as err:
            raise ValueError(f'not a {kind} snapshot: {err!r}') from None
        if fmt != BANK_FORMAT:
            raise ValueError(f'snapshot format {fmt!r} is not {BANK_FORMAT}')
        if names != list(self.channels):
            raise ValueError(f'snapshot channels {names} do not match the channels '
                             f'{list(self.channels)}')
        parsed = {}
        for name, channel in self.channels.items():
            try:
                parsed[name] = channel.check_snapshot(states[name])
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f'channel {name!r}: {err}') from None
        for name, channel in self.channels.items():
            channel.restore_checked(parsed[name])
