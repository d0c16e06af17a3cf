"""
ROS 2 parameters files of an experiment: read, merged and written.

One file (a section per node, ``/**`` for shared entries, each with
``ros__parameters``) describes an experiment.  :func:`load_config` reads it into
``{node: values}`` validated by :func:`.schema.validate`, as the nodes read the
same file through rcl; :func:`merge_files` applies several files in order as
several ``--params-file`` arguments would; :func:`dump_file` writes a document that
ROS 2 reads back the same (the dialect is :mod:`.ros_yaml`); :func:`write_atomic` is
the one atomic file write (parameters files, state files, candidate models).
"""

import os
import tempfile
from typing import Any, Callable, IO, Iterable, Mapping, TextIO

from . import ros_yaml
from .schema import ConfigError, NODES, OPTIONAL_NODES, param, validate

__all__ = ['load_config', 'load_text', 'merge_files', 'dump_file', 'packaged_config',
           'read_sections', 'write_atomic', 'FILE_KEYS']

#: Parameters whose value is a file path, taken relative to the parameters file that
#: gives it (by ``simulate``, the launch files and the nodes' ``--params-file`` alike).
FILE_KEYS = ('density', 'density_after', 'csv_path')


def dump_file(doc: Mapping[str, Any], stream: TextIO) -> None:
    """Write ``doc`` (``{node: {'ros__parameters': {...}}}``) as ROS 2 reads it back."""
    ros_yaml.dump(doc, stream)


def packaged_config(name: str) -> str:
    """Return the path of a parameters file shipped in the package's ``config/``."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    source = os.path.join(root, 'config', name)
    if os.path.exists(source):
        return source
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('preisach_ff'), 'config', name)


def load_config(path: str | os.PathLike[str], base_dir: str | os.PathLike[str] | None = None
                ) -> dict[str, Any]:
    """
    Read a ROS 2 parameters file into ``{node: values}`` for the three nodes.

    Sections are matched by node name (with or without a leading ``/`` or a
    namespace); ``/**`` entries apply to every node that declares them.  Sections
    of other nodes (e.g. ``recorder``) are returned unvalidated.  Nested mappings
    are per-channel sections (``x: {gain: 8000.0}``), flattened into dotted names
    (``x.gain``) as rclpy does.  Relative density (also ``<channel>.density``)
    and CSV paths are taken relative to ``base_dir`` (default the file's
    directory) when they exist there.
    """
    return _validated(_read(path, base_dir))


def load_text(text: str, base_dir: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """
    Read the text of a ROS 2 parameters file as :func:`load_config` reads a file.

    E.g. the run's parameters file kept in a recording's metadata record;
    relative file paths are taken relative to ``base_dir`` (default: kept).
    """
    try:
        doc = ros_yaml.load(text)
    except ros_yaml.YAMLError as err:
        raise ConfigError('file', '<text>', f'cannot read parameters: {err}') from None
    return _validated(_sections(doc, '<text>', base_dir))


def _validated(sections):
    """Return ``{node: values}`` of flattened sections, the three nodes validated."""
    shared = sections.pop('**', {})
    stray = sorted(k for k in shared if not any(param(node, k)
                                                for node in NODES + OPTIONAL_NODES))
    if stray:
        raise ConfigError('/**', stray[0], 'is not a parameter of any node')

    def own(node):                  # ``/**`` then the node's section, as rcl applies them
        values = {k: v for k, v in shared.items() if param(node, k) is not None}
        values.update(sections.pop(node, {}))
        return validate(node, values)

    result = {node: own(node) for node in NODES}
    # the optional nodes only with their own section
    result.update({node: own(node) for node in OPTIONAL_NODES if node in sections})
    result.update(sections)
    return result


def merge_files(paths: Iterable[str | os.PathLike[str]]) -> dict[str, Any]:
    """
    Return the parameters document of several files applied in order.

    As with several ``--params-file`` arguments, a later file's entry wins over
    an earlier one's, key by key within a section; a node's own section beats
    ``/**`` (see :func:`load_config`).  File paths in it are made absolute, so the
    document (written with :func:`dump_file`) loads from anywhere.
    """
    merged: dict[str, dict[str, Any]] = {}
    for path in paths:
        for name, values in _read(path).items():
            merged.setdefault(name, {}).update(values)
    return {('/**' if name == '**' else name): {'ros__parameters': values}
            for name, values in merged.items()}


def read_sections(path: str | os.PathLike[str], resolve: bool = True
                  ) -> dict[str, dict[str, Any]]:
    """
    Return ``{section: flattened values}`` of one parameters file, unvalidated.

    Section names as :func:`load_config` matches them (``'**'`` for ``/**``); with
    ``resolve``, relative file paths that exist next to the file made absolute.
    """
    return _read(path) if resolve else _read(path, base_dir=False)


def _read(path, base_dir=None):
    """Return ``{section: flattened values}`` of a parameters file, file paths resolved."""
    try:
        with open(path) as f:
            doc = ros_yaml.load(f)
    except (OSError, ros_yaml.YAMLError) as err:
        raise ConfigError('file', os.fspath(path), f'cannot read parameters: {err}') from None
    return _sections(doc, os.fspath(path), os.path.dirname(os.path.abspath(path))
                     if base_dir is None else base_dir or None)


def _sections(doc, source, base_dir):
    """Return ``{section: flattened values}`` of a document, paths resolved in ``base_dir``."""
    if not isinstance(doc, dict):
        raise ConfigError('file', source, 'expected a mapping of node sections')
    sections = {}
    for name, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ConfigError(str(name), 'ros__parameters', 'each section needs a '
                              'ros__parameters mapping')
        values = _flatten(body['ros__parameters'])
        for key, value in values.items():
            if base_dir is not None and key.rpartition('.')[2] in FILE_KEYS \
                    and value and isinstance(value, str) and not os.path.isabs(value) \
                    and os.path.exists(os.path.join(base_dir, value)):
                values[key] = os.path.abspath(os.path.join(base_dir, value))
        sections.setdefault(str(name).strip('/').split('/')[-1] or '**', {}).update(values)
    return sections


def _flatten(mapping, prefix=''):
    """Flatten nested mappings into dotted names, as rclpy does with a parameters file."""
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def write_atomic(path: str | os.PathLike[str], write: Callable[[IO[Any]], Any],
                 binary: bool = False) -> None:
    """
    Write ``path`` atomically: ``write(file)`` into a temporary file beside it, then rename.

    The temporary file is flushed and ``fsync``-ed, renamed over ``path``
    (``os.replace``) and the directory synced: a reader (or a process restarted
    after SIGKILL) sees the old complete file or the new one, never a part;
    nothing is left behind on an error.  The directory is created if missing.
    """
    path = os.path.abspath(os.fspath(path))
    directory = os.path.dirname(path)
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix='.' + os.path.basename(path) + '.', dir=directory)
    try:
        with os.fdopen(fd, 'wb' if binary else 'w') as f:
            write(f)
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
