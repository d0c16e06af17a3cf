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

from ..experiment.schema import ConfigError
from ..io import state_file

__all__ = ['StateKeeper', 'MODEL_KEYS']

#: Parameters whose values a state must have been taken with (besides the channels,
#: mesh, mode and density digest that the banks check themselves).
MODEL_KEYS = ('input_range', 'output_range')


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

    Notes
    -----
    The file is ``{'format': 1, 'node': <name>, 'model': {<MODEL_KEYS, also
    per channel>}, 'bank': bank.snapshot(), 'written_ns': <wall time>, ...extra}``.

    """

    def __init__(self, node, values, bank, extra=None):
        self.node, self.bank = node, bank
        self.path = values['state_file']
        self._name = node.get_name()
        self._model = {k: v for k, v in sorted(values.items())
                       if k.rpartition('.')[2] in MODEL_KEYS}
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
        try:
            doc = state_file.read(self.path, self._name)
            if doc is None:
                self.node.get_logger().info(
                    f'no state file {self.path} yet: starting from the initial memory')
                return None
            if doc.get('model') != self._model:
                raise ValueError(f'written for {doc.get("model")}, the model has '
                                 f'{self._model}')
            self.bank.restore(doc['bank'])
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(self._name, 'state_file', f'refused {self.path}: {err}') from None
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
                'model': self._model, 'bank': self.bank.snapshot(),
                'written_ns': time.time_ns(), **self._extra()})
            self.writes += 1
        except (OSError, ValueError) as err:
            self.node.get_logger().error(f'cannot write state file {self.path}: {err}',
                                         throttle_duration_sec=10.0)
