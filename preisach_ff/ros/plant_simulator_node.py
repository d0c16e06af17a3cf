"""
ROS 2 node ``plant_simulator``: simulated hysteretic actuators driven by commands.

Executable ``plant_simulator``.  Each command (``commands``,
``std_msgs/Float64MultiArray``, one value per channel) steps every channel's
:class:`~preisach_ff.core.plant.Plant` (a Preisach model, optional input lag and
noise) and is answered by one ``output`` (``sensor_msgs/JointState``) with the
command's stamp, standing in for a real actuator driver; it counts what it handles and
loses on ``/diagnostics`` as the compensator does, and ``~/reset`` resets the plants.
Its model keys are live, ``density_after``/``change_at`` make it drift, and with
``state_file`` its memory survives restarts.

Topics, the reasons a command is rejected, drift and restarts: ``docs/nodes.md``; the
parameters (listed by ``--help``): ``docs/configuration.md``.
"""

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from . import params, runtime
from ..experiment import build, contract, schema
from ..experiment.pairing import StampGrid
from ..io import cdr, loop_step, state_file
from .health import Histogram, listing, non_finite
from .live_parameters import LiveParameters
from .loop import LoopNode
from .runtime import wall_seconds
from .state import state_model, StateKeeper

__all__ = ['PlantSimulatorNode', 'REASONS', 'main']

#: Reasons a command message is dropped for.
REASONS = ('wrong_length', 'non_finite', 'invalid', 'malformed')

_DEPTH = 1000

#: Seconds between two looks at the command stamps for a drift's ``change_at``.
DRIFT_POLL_S = 0.01


class PlantSimulatorNode(LoopNode, Node):
    """Simulated plants behind ROS topics (see the module docstring)."""

    NODE_NAME = 'plant_simulator'
    PERIOD_KEY, TIMEOUT_KEY, REASONS = 'command_period', 'command_timeout', REASONS

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        self._start_loop()
        self.plants = build.build_plants(self._values)
        self._first_stamp_ns = None
        self.drift = None
        #: The compiled way of the common command (noise-free plants; None with noise);
        #: holds the time base either way.
        self.step = loop_step.PlantStep(self.plants, self._codec, self.health.grid,
                                        self.health.late)
        self._fast = None if self.plants.noisy else self.step
        self._warm_up()
        self.state = StateKeeper(self, self._values, self.plants,
                                 extra=lambda: {'time_base_ns': self.step.first_ns,
                                                'drift_stamp_ns': self._first_stamp_ns,
                                                'drifted': self.drift is None})
        self.drift = build.plant_drift(self._values)
        self._drifted_before()
        restored = self.state.load()
        if restored is not None:  # plant time continues through the downtime
            self.step.first_ns = restored.get('time_base_ns')
            self._first_stamp_ns = restored.get('drift_stamp_ns')
        #: Called with the bytes of every command taken and output published (a composed
        #: recorder's taps), or None.
        self.commands_tap = self.output_tap = None
        self._output = self.create_publisher(JointState, contract.TOPICS['output'].name,
                                             runtime.qos('reliable', _DEPTH))
        self.health.watch_output(self._output, 'output has no subscriber',
                                 local=lambda: self.output_tap is not None)
        self._commands = self.create_subscription(
            Float64MultiArray, contract.TOPICS['commands'].name, self.handle_commands,
            runtime.qos(self._values['command_reliability'], self._values['command_depth']),
            raw=True)
        self.health.endpoints.append(self._commands)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._weights = {}
        self.live = LiveParameters(self, 'plant_simulator', self._values,
                                   schema.LIVE_MODEL_KEYS + ('channels',),
                                   self._check_change, self._apply_change)
        if self.drift is not None:
            self.create_timer(DRIFT_POLL_S, self._poll_drift)
        self.get_logger().info(
            f'simulating {listing(self.channels)}: mesh {self._values["mesh"]}, '
            f'{self._values["mode"]} {self._values["density"]} plant, '
            f'lag {self._values["lag_time_constant"]:g} s, noise {self._values["noise_std"]:g}'
            + ''.join(f', {k} = {v}' for k, v in self._values.items() if '.' in k))

    def _warm_up(self):
        """Compile or load both ways of a command before the first (a rehearsal)."""
        runtime.warm_up(self.plants, lambda plants: plants.step(0.0, [0.0] * len(plants)))
        grid, late = StampGrid(1, 1.0), Histogram()
        rehearsal = loop_step.PlantStep(self.plants, self._codec, grid, late)
        rehearsal.first_ns, grid.last_ns = 0, 0
        data = cdr.encode_commands(1, [0.0] * len(self.channels))
        runtime.warm_up(self.plants, lambda plants: rehearsal(data, 1))

    def handle_commands(self, data):
        """Answer one serialized command: the subscription's callback, for direct calls too."""
        start = wall_seconds()
        if self.commands_tap is not None:
            self.commands_tap(data)
        now_ns = self.get_clock().now().nanoseconds
        # after a rejected command the next accepted one goes the general way: it
        # counts the rejected ones between (Health.stamped)
        if (self._fast is not None and not self.health.rejected_stamps
                and self._fast(data, now_ns) > 0):
            compute = wall_seconds() - start
            output = self._fast.output()
            self._output.publish(output)
            if self.output_tap is not None:
                self.output_tap(output)
            self.health.record(compute, wall_seconds() - start)
            return
        self._handle_general(data, now_ns, start)

    def _handle_general(self, data, now_ns, start):
        """Take any command the general way: decode, check, count, answer."""
        step = self.step
        try:
            stamp_ns, values = cdr.decode_commands(data)
        except cdr.CdrError as err:
            self.health.reject('malformed', str(err))
            return
        if len(values) != len(self.channels):
            self.health.reject('wrong_length', f'{len(values)} values for '
                               f'{len(self.channels)} channels', stamp_ns)
            return
        if not np.isfinite(values).all():
            self.health.reject('non_finite', non_finite(self.channels, values), stamp_ns)
            return
        if step.first_ns is None:
            step.first_ns = now_ns
        t = (now_ns - step.first_ns) * 1e-9
        compute = wall_seconds()
        try:
            outputs = self.plants.step(t, values)
        except ValueError as err:
            self.health.reject('invalid', str(err), stamp_ns)
            return
        compute = wall_seconds() - compute
        if stamp_ns is not None:
            self.health.stamped(stamp_ns, now_ns)
        output = self._codec.encode(now_ns if stamp_ns is None else stamp_ns, outputs)
        self._output.publish(output)
        if self.output_tap is not None:
            self.output_tap(output)
        self.health.record(compute, wall_seconds() - start)

    def _check_change(self, running, proposed, changed):
        """Check a live model change (:class:`LiveParameters`); ValueError with the reason."""
        if proposed['channels'] != running['channels']:
            raise schema.ConfigError('plant_simulator', 'channels', 'the channels cannot '
                                     f'change while the node runs ({running["channels"]})')
        build.swapped_models(running, proposed, 'plant_simulator', self._weights)

    def _apply_change(self, running, proposed, changed):
        """Swap the plants' models (memory carried, the output its new value)."""
        self.plants.swap(build.swapped_models(running, proposed, 'plant_simulator',
                                              self._weights))
        self.step.rebind(self.plants)   # a swap rejoins the bank's arrays
        self._weights.clear()
        self._values = proposed
        self.state.model = state_model(proposed, self.plants)
        self.state.write()
        self.get_logger().info('plant model changed: ' + ', '.join(
            f'{k} = {proposed[k]}' for k in changed))

    def _drifted_before(self):
        """Take the after-change models first if the state file was written after the drift."""
        if self.drift is None or not self._values['state_file']:
            return
        try:
            doc = state_file.read(self._values['state_file'], self.get_name())
        except ValueError:
            return          # StateKeeper.load refuses it with the reason
        if doc is not None and doc.get('drifted'):
            self.plants.swap(self.drift.models)
            self.step.rebind(self.plants)
            self.drift = None
            self.get_logger().info('the state file was written after the drift: the plant '
                                   'starts with its after-change model')

    def _poll_drift(self):
        """Apply the drift once the command stamps pass ``change_at`` (reference time)."""
        last, first = self.health.grid.last_ns, self._first_stamp_ns
        if first is None and last is not None:
            first = self._first_stamp_ns = last
        if self.drift is None or last is None or (last - first) * 1e-9 < self.drift.at:
            return
        self.plants.swap(self.drift.models)
        self.step.rebind(self.plants)
        self.drift = None
        self.state.model = state_model(self._values, self.plants)
        self.state.write()
        self.get_logger().info(f'drift: the plant took its after-change model at '
                               f'{(last - first) * 1e-9:.3f} s of reference time')

    def commands_matched(self):
        """Return the number of publishers matched to the ``commands`` subscription."""
        return self._commands.get_publisher_count()

    def _on_reset(self, request, response):
        for plant in self.plants.values():
            plant.reset()
        self.step.first_ns = None
        self.health.resets += 1
        response.success = True
        response.message = f'reset {len(self.plants)} plant(s)'
        self.get_logger().info(response.message)
        return response


def main(args=None):
    """Run the plant simulator node; exit status 2 on a bad parameter."""
    return runtime.run_node(PlantSimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
