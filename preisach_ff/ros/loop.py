"""
The start and the stop the loop's message-driven nodes share: compensator and plant simulator.

Each reads its parameters (:func:`preisach_ff.ros.params.load`), keeps its channels and
their codec, counts its input stream in a :class:`~preisach_ff.ros.health.Health` on the
stamp grid of that stream, and, when it stops, publishes its final ``/diagnostics``
(``stream: stopped``) and writes its state file.
"""

from ..experiment.pairing import StampGrid
from ..io import cdr
from . import params
from .health import Health

__all__ = ['LoopNode']


class LoopNode:
    """
    Mixin of a loop node, before ``rclpy``'s ``Node`` (or ``LifecycleNode``) in its bases.

    ``NODE_NAME`` names the node and its schema; ``PERIOD_KEY`` and ``TIMEOUT_KEY``
    the parameters of its input's stamp grid (expected period, 0: learned; longest
    step that is no gap), ``REASONS`` the reasons an input is rejected for.
    """

    NODE_NAME = ''
    PERIOD_KEY = TIMEOUT_KEY = ''
    REASONS = ()

    def _start_loop(self, values=None, saturation=False):
        """Keep ``values`` (default: load the node's parameters), channels, codec, health."""
        self._values = params.load(self, self.NODE_NAME) if values is None else values
        self.channels = list(self._values['channels'])
        self._codec = cdr.JointStateCodec(self.channels)
        self.health = Health(self, self.REASONS, self.channels if saturation else (),
                             grid=StampGrid(self._values[self.PERIOD_KEY] * 1e9,
                                            self._values[self.TIMEOUT_KEY] * 1e9))

    def finish_loop(self):
        """Publish the final report (``stream: stopped``), then write the state file."""
        health, state = getattr(self, 'health', None), getattr(self, 'state', None)
        if health is not None:
            health.final()
        if state is not None:
            state.write()

    def destroy_node(self):
        """Finish the loop (:meth:`finish_loop`), then destroy the node."""
        self.finish_loop()
        return super().destroy_node()
