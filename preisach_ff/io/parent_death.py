"""
The Linux parent-death signal: a child process that ends when the process that started it dies.

``prctl(PR_SET_PDEATHSIG, sig)`` (through ``ctypes``: no library wraps the one
call) has the kernel send ``sig`` to the calling process when its parent --
precisely, the *thread* of the parent that started it -- ends, by a crash or a
``SIGKILL`` too.  The supervisors' children (:mod:`preisach_ff.app.processes`)
call it between fork and exec; a worker process of a pool (the online
identifier's refits, :mod:`preisach_ff.ros.online_identifier_node`) calls it
first in its initializer.  ROS-free and importable anywhere (the ``ros`` layer
must not import ``app``), which is why it lives in this low layer.
"""

import ctypes
import os
import signal
import sys
from typing import Any

__all__ = ['PARENT_DEATH_SIGNAL', 'die_with_parent', 'resolve']

#: What a child receives when its parent dies (a node stops cleanly on it).
PARENT_DEATH_SIGNAL = signal.SIGTERM

_PR_SET_PDEATHSIG = 1   # <linux/prctl.h>

_PRCTL: list = []


def resolve() -> Any:
    """Return libc's ``prctl`` (resolved once: call before a fork), or None off Linux."""
    if not _PRCTL:
        prctl = None
        if sys.platform.startswith('linux'):
            prctl = ctypes.CDLL(None, use_errno=True).prctl
            prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong,
                              ctypes.c_ulong]
            prctl.restype = ctypes.c_int
        _PRCTL.append(prctl)
    return _PRCTL[0]


def die_with_parent(sig: int = PARENT_DEATH_SIGNAL, parent: int | None = None) -> None:
    """
    Have this process receive ``sig`` when its parent dies (Linux; elsewhere nothing).

    ``parent``: the pid the caller expects as its parent; already gone (the
    child was reparented before the call), ``sig`` is sent at once.  Safe
    between fork and exec once :func:`resolve` ran in the parent: one ``prctl``
    call.
    """
    prctl = resolve()
    if prctl is not None:
        prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if parent is not None and os.getppid() != parent:
        os.kill(os.getpid(), sig)
