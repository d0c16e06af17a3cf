"""
Bank snapshots: the memory of every channel as one JSON-serializable dict.

A bank (of compensators or of plants) is restored all channels or none: every
channel's state is checked by its own ``check_snapshot`` before any is applied.
"""

from typing import Any, Mapping

__all__ = ['BANK_FORMAT', 'take', 'restore']

#: Format number of a bank snapshot.
BANK_FORMAT = 1


def take(members: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``{'format', 'channels', 'states'}`` of ``members`` (name -> channel)."""
    return {'format': BANK_FORMAT, 'channels': list(members),
            'states': {name: member.snapshot() for name, member in members.items()}}


def restore(kind: str, state: Any, members: Mapping[str, Any]) -> None:
    """
    Restore ``members`` (name -> channel) from a :func:`take` snapshot, all or none.

    Raises ``ValueError`` naming the reason (not a ``kind`` snapshot, another
    format, other channel names, or a channel's own reason) and then changes
    nothing.
    """
    try:
        fmt, names, states = state['format'], list(state['channels']), state['states']
    except (KeyError, TypeError) as err:
        raise ValueError(f'not a {kind} snapshot: {err!r}') from None
    if fmt != BANK_FORMAT:
        raise ValueError(f'snapshot format {fmt!r} is not {BANK_FORMAT}')
    if names != list(members):
        raise ValueError(f'snapshot channels {names} do not match the channels '
                         f'{list(members)}')
    parsed = {}
    for name, member in members.items():
        try:
            parsed[name] = member.check_snapshot(states[name])
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f'channel {name!r}: {err}') from None
    for name, member in members.items():
        member._apply(parsed[name])
