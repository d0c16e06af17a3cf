"""
State files: a node's memory as JSON, written atomically, read back with checks.

A write goes to a temporary file in the same directory, is flushed and
``fsync``-ed, then renamed over the old file (``os.replace``) and the
directory is synced: a reader (or a process restarted after SIGKILL) sees the
previous complete file or the new complete file, never a part of one.
"""

import json
import os
import tempfile
from typing import Any, Mapping

__all__ = ['FORMAT', 'write', 'read']

#: Format number of the file (the key ``format``).
FORMAT = 1


def write(path: str | os.PathLike[str], node: str, state: Mapping[str, Any]) -> None:
    """
    Write ``{'format', 'node', **state}`` to ``path`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The state file; its directory is created if missing.
    node : str
        Name of the node that owns the state (checked by :func:`read`).
    state : dict
        JSON-serializable content (e.g. a bank's ``snapshot()``).

    """
    path = os.path.abspath(os.fspath(path))
    directory = os.path.dirname(path)
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix='.' + os.path.basename(path) + '.', dir=directory)
    try:
        with os.fdopen(fd, 'w') as f:
            json.dump({'format': FORMAT, 'node': node, **state}, f, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def read(path: str | os.PathLike[str], node: str) -> dict[str, Any] | None:
    """
    Return the state in ``path`` (as written by :func:`write`), or None if there is none.

    Raises ``ValueError`` with the reason when the file cannot be read, is not
    JSON, has another format, or belongs to another node.
    """
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as err:
        raise ValueError(f'cannot read {path}: {err}') from None
    if not isinstance(doc, dict) or doc.get('format') != FORMAT:
        raise ValueError(f'{path} is not a state file of format {FORMAT}')
    if doc.get('node') != node:
        raise ValueError(f'{path} holds the state of {doc.get("node")!r}, not of {node!r}')
    return doc
