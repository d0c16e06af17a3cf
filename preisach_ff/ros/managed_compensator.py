"""
ROS 2 node ``compensator`` as a managed (lifecycle) node: executable ``managed_compensator``.

The compensator of :mod:`preisach_ff.ros.compensator_node` behind the ROS 2 node
lifecycle (``rclpy.lifecycle``): ``configure`` validates the parameters and loads the
model (a bad one fails the transition, the reason logged), ``activate`` starts taking
references and publishing commands, ``deactivate`` stops both (the command held, the
state file written), ``cleanup`` frees the bank, ``shutdown`` frees it and ends the
process.  The kernels of the parameters it starts with are compiled (or loaded) before
the first transition, so that a cold ``configure`` does not stall the executor.  Topics,
services, parameters and ``/diagnostics`` are the compensator's
(docs/nodes.md, docs/closed_loop.md).
"""

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.task import Future

from . import params, runtime
from ..experiment import build, schema
from .compensator_node import CompensatorNode, LIVE_PARAMETERS, warm_up
from .live_parameters import LiveParameters

__all__ = ['ManagedCompensatorNode', 'main']

_SUCCESS, _FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class ManagedCompensatorNode(CompensatorNode, LifecycleNode):
    """The compensator as a lifecycle node (see the module docstring)."""

    EXECUTABLE = 'managed_compensator'

    def __init__(self, **kwargs):
        LifecycleNode.__init__(self, self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        params.declare(self, self.NODE_NAME)
        self.bank = self.health = self.state = self.live = None
        self._active, self._made = False, ()
        #: References that came while the node was not active (not answered).
        self.ignored = 0
        #: Completes when the node is shut down (the process then ends).
        self.finished = Future()
        self._rehearse()

    def _rehearse(self):
        """
        Compile or load the kernels of the parameters as started, before any transition.

        A cold install compiles for seconds: done here, before the executor spins, it
        stalls no transition (``configure`` then finds them compiled); parameters that do
        not validate are left to ``configure`` to report.
        """
        try:
            values = schema.validate(self.NODE_NAME, params.read(self, self.NODE_NAME))
            warm_up(build.build_bank(values), list(values['channels']))
        except (schema.ConfigError, OSError, ValueError):
            pass

    def _entities(self):
        return {*self.publishers, *self.subscriptions, *self.timers, *self.services}

    # ------------------------------------------------------------------ transitions
    def on_configure(self, state):
        """Validate the parameters, build the bank, restore its memory; FAILURE with the why."""
        before = self._entities()
        try:
            values = schema.validate(self.NODE_NAME, params.read(self, self.NODE_NAME))
            self._start(values, self.create_lifecycle_publisher)
        except (schema.ConfigError, OSError, ValueError) as err:
            self.get_logger().error(f'configure failed: {err}')
            self._made = self._entities() - before
            self._free()
            return _FAILURE
        self._made = self._entities() - before
        if self.live is None:
            self.live = LiveParameters(self, self.NODE_NAME, self._values, LIVE_PARAMETERS,
                                       self._check_change, self._apply_change)
        self.live.values = self._values
        self.get_logger().info('configured (inactive: references are not answered)')
        return _SUCCESS

    def on_activate(self, state):
        """Answer references from the next one on (it sets the time base, as after a gap)."""
        self.bank.resync()
        self.health.grid.last_ns = None     # the references while inactive are no loss
        self.health.resume()
        self._active = True
        self.get_logger().info('active: answering references')
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Stop answering; hold the command; write the state file; the final report."""
        self._active = False
        result = super().on_deactivate(state)
        self.finish_loop()
        self.get_logger().info('inactive: the command is held, references are not answered')
        return result

    def on_cleanup(self, state):
        """Free the bank, its publishers and subscription (configure builds them anew)."""
        self._free()
        self.get_logger().info('cleaned up')
        return _SUCCESS

    def on_shutdown(self, state):
        """Write the state file and the final report if configured, free all; end the process."""
        self._active = False
        if self.bank is not None:
            self.finish_loop()
        self._free()
        self.finished.set_result(True)
        return _SUCCESS

    def _free(self):
        """Destroy what the last configure made; drop the bank."""
        for entity in self._made:
            if entity in self._managed_entities:
                self.destroy_lifecycle_publisher(entity)
            elif entity in set(self.publishers):
                self.destroy_publisher(entity)
            elif entity in set(self.subscriptions):
                self.destroy_subscription(entity)
            elif entity in set(self.timers):
                self.destroy_timer(entity)
            elif entity in set(self.services):
                self.destroy_service(entity)
        self._made = ()
        self.bank = self.health = self.state = self.step = None

    # ------------------------------------------------------------------ references
    def handle_reference(self, data):
        """Answer one serialized reference while active; count it ignored otherwise."""
        if self._active:
            CompensatorNode.handle_reference(self, data)
        else:
            self.ignored += 1
            self.health.extra['ignored_inactive'] = self.ignored

    def _update_extra(self):
        super()._update_extra()
        self.health.extra['ignored_inactive'] = self.ignored

    # ------------------------------------------------------------------ parameters
    def _check_change(self, running, proposed, changed):
        if self.bank is not None:       # unconfigured: configure validates them
            super()._check_change(running, proposed, changed)

    def _apply_change(self, running, proposed, changed):
        if self.bank is None:
            self._values = proposed
        else:
            super()._apply_change(running, proposed, changed)


def main(args=None):
    """Run the managed compensator until shut down (or SIGINT/SIGTERM); 2: bad parameter."""
    return runtime.run_node(ManagedCompensatorNode, args, until_done=True)


if __name__ == '__main__':
    raise SystemExit(main())
