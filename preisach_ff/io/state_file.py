"""
State files: a node's memory as JSON, written atomically, read back with checks.

A write goes to a temporary file in the same directory, is flushed and
``fsync``-ed, then renamed over the old file (``os.replace``) and the
directory is synced (:func:`preisach_ff.experiment.params_file.write_atomic`): a
reader (or a process restarted after SIGKILL) sees the
previous complete file or the new complete file, never a part of one.
"""

import json
import os
from typing import Any, Mapping

from ..experiment import params_file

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
    params_file.write_atomic(path, lambda f: json.dump({'format': FORMAT, 'node': node,
                                                        **state}, f, allow_nan=False))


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
