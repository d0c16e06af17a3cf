"""
A node's memory across restarts: parameters ``state_file`` and ``state_period``.

:class:`StateKeeper` loads the state file at start (a missing file is a fresh
start; a file that does not fit the node's model is refused with the reason,
as :class:`~preisach_ff.experiment.schema.ConfigError` on ``state_file``, so
the node exits with status 2), writes it atomically
(:mod:`preisach_ff.io.state_file`) every ``state_period`` seconds from a timer
in the executor thread, i.e. between two messages, and at shutdown.
"""

import time

from ..experiment import schema
from ..experiment.schema import ConfigError
from ..io import state_file

__all__ = ['StateKeeper', 'RANGE_KEYS', 'range_keys', 'state_model', 'model_digests']

#: Parameters whose values a state must have been taken with (besides the channels,
#: mesh, mode and density digest that the banks check themselves).
RANGE_KEYS = ('input_range', 'output_range')


def range_keys(values):
    """Return the :data:`RANGE_KEYS` entries of a node's values (also per channel)."""
    return {k: v for k, v in sorted(values.items()) if k.rpartition('.')[2] in RANGE_KEYS}


def state_model(values, bank):
    """
    Return what a state file records of the running model (it belongs to that model).

    Per channel the density parameter and digest (informative: the refusal
    names them), and the :data:`RANGE_KEYS` (checked).
    """
    return {'ranges': range_keys(values), 'channels': {
        name: {'density': schema.channel_values(values, name)['density'],
               'digest': c.model.digest} for name, c in bank.channels.items()}}


def model_digests(bank):
    """Return ``{'model_digest': digest}`` (one channel) or per channel ``model_digest.<name>``."""
    if len(bank.channels) == 1:
        return {'model_digest': next(iter(bank.channels.values())).model.digest}
    return {f'model_digest.{name}': c.model.digest for name, c in bank.channels.items()}


class StateKeeper:
    """
    The state file of a node holding a bank (``snapshot()``/``restore()``).

    Parameters
    ----------
    node : rclpy.node.Node
        The node (logger, timer).
    values : dict
        Its validated parameters (``state_file``, ``state_period``, the model keys).
    bank : CompensatorBank or PlantBank
        What is saved and restored.
    extra : callable, optional
        Returns more JSON-serializable entries to save (e.g. a time base).
    model : dict, optional
        The running model (:func:`state_model`); after a live swap the node sets
        :attr:`model` to the new one, so the file keeps belonging to the model
        that runs: a restart with the swapped-in model's parameters is accepted,
        one with the model of the start refused.

    Notes
    -----
    The file is ``{'format': 1, 'node': <name>, 'model': {<RANGE_KEYS, also
    per channel>}, 'models': {<channel>: {density, digest}}, 'bank':
    bank.snapshot(), 'written_ns': <wall time>, ...extra}``.

    """

    def __init__(self, node, values, bank, extra=None, model=None):
        self.node, self.bank = node, bank
        self.path = values['state_file']
        self._name = node.get_name()
        self.model = model or {'ranges': range_keys(values), 'channels': {}}
        self._extra = extra or dict
        self.writes = 0
        if self.path and values['state_period'] > 0.0:
            node.create_timer(values['state_period'], self.write)

    def load(self):
        """
        Restore the bank from the state file; return the file's content (None: fresh).

        Raises :class:`ConfigError` (``<node>.state_file``) with the reason when
        the file is unreadable or was written for another model.
        """
        if not self.path:
            return None
        doc = None
        try:
            doc = state_file.read(self.path, self._name)
            if doc is None:
                self.node.get_logger().info(
                    f'no state file {self.path} yet: starting from the initial memory')
                return None
            if doc.get('model') != self.model['ranges']:
                raise ValueError(f'written for {doc.get("model")}, the model has '
                                 f'{self.model["ranges"]}')
            self.bank.restore(doc['bank'])
        except (KeyError, TypeError, ValueError) as err:
            written = ', '.join(f'{name}: density {m.get("density")!r} (digest '
                                f'{str(m.get("digest"))[:12]})' for name, m in
                                (doc.get('models') or {}).items()) if isinstance(doc, dict) else ''
            hint = (f'; it belongs to the model {written} (start with that model, or remove '
                    'the file to start from the initial memory)' if written else '')
            raise ConfigError(self._name, 'state_file',
                              f'refused {self.path}: {err}{hint}') from None
        age = (time.time_ns() - doc.get('written_ns', 0)) * 1e-9
        self.node.get_logger().info(
            f'restored the memory of {len(self.bank.names)} channel(s) from {self.path} '
            f'(written {age:.3g} s ago)')
        return doc

    def write(self):
        """Write the state file now (no-op without one); log a failure, never raise."""
        if not self.path:
            return
        try:
            state_file.write(self.path, self._name, {
                'model': self.model['ranges'], 'models': self.model['channels'],
                'bank': self.bank.snapshot(),
                'written_ns': time.time_ns(), **self._extra()})
            self.writes += 1
        except (OSError, ValueError) as err:
            self.node.get_logger().error(f'cannot write state file {self.path}: {err}',
                                         throttle_duration_sec=10.0)
