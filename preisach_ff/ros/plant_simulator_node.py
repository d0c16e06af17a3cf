"""
ROS 2 node ``plant_simulator``: simulated hysteretic actuators driven by commands.

Topics
------
``commands`` (in, ``std_msgs/Float64MultiArray``, reliable, keep-last 1000)
    One command per channel in the order of parameter ``channels``.  Each
    message steps every channel's :class:`~preisach_ff.plant.Plant` at the
    receive time (node clock; seconds relative to the first command received,
    which only matters for the input lag) and is answered by one output.
``output`` (out, ``sensor_msgs/JointState``, reliable, keep-last 1000)
    ``name[]`` the channels, ``position[]`` the outputs ``y``,
    ``header.stamp`` the receive time of the command.
``/diagnostics`` (out, 1 Hz)
    ``handled``, ``rejected.<reason>`` (``wrong_length``, ``non_finite``),
    compute time (see :class:`preisach_ff.ros.health.Health`).

Services
--------
``~/reset`` (``std_srvs/Trigger``)
    Restore every plant's initial memory, lag state and noise generator.

Parameters are those of ``schema.SCHEMAS['plant_simulator']``, all read-only;
a bad value at start-up logs one error line and exits with status 2.
"""

import math

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from . import params, runtime
from ..experiment import build, contract
from .health import Health
from .runtime import wall_seconds

__all__ = ['PlantSimulatorNode', 'REASONS', 'main']

#: Reasons a command message is dropped for.
REASONS = ('wrong_length', 'non_finite', 'invalid')

_DEPTH = 1000


class PlantSimulatorNode(Node):
    """Simulated plants behind ROS topics (see the module docstring)."""

    NODE_NAME = 'plant_simulator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._values = params.load(self, 'plant_simulator')
        self.plants = build.build_plants(self._values)
        self.channels = list(self._values['channels'])
        self._first_ns = None
        self.health = Health(self, REASONS)
        self._output = self.create_publisher(JointState, contract.TOPICS['output'].name,
                                             runtime.qos('reliable', _DEPTH))
        self.health.publishers.append(self._output)
        self._commands = self.create_subscription(
            Float64MultiArray, contract.TOPICS['commands'].name, self._on_commands,
            runtime.qos('reliable', _DEPTH))
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.get_logger().info(
            f'simulating {self.channels}: mesh {self._values["mesh"]}, '
            f'{self._values["mode"]} {self._values["density"]} plant, '
            f'lag {self._values["lag_time_constant"]:g} s, noise {self._values["noise_std"]:g}')

    def _on_commands(self, msg):
        self._handle_commands(msg)
        runtime.take_waiting(self._commands, self._handle_commands)

    def _handle_commands(self, msg):
        start = wall_seconds()
        now = self.get_clock().now()
        data = msg.data
        if len(data) != len(self.channels):
            self.health.reject('wrong_length', f'{len(data)} values for {len(self.channels)} '
                               'channels')
            return
        if not all(math.isfinite(u) for u in data):
            self.health.reject('non_finite', f'{list(data)}')
            return
        now_ns = now.nanoseconds
        if self._first_ns is None:
            self._first_ns = now_ns
        t = (now_ns - self._first_ns) * 1e-9
        compute = wall_seconds()
        try:
            outputs = [self.plants[name].step(t, u) for name, u in zip(self.channels, data)]
        except ValueError as err:
            self.health.reject('invalid', str(err))
            return
        compute = wall_seconds() - compute
        out = JointState(name=self.channels, position=outputs)
        out.header.stamp = now.to_msg()
        self._output.publish(out)
        self.health.record(compute, wall_seconds() - start)

    def _on_reset(self, request, response):
        for plant in self.plants.values():
            plant.reset()
        self._first_ns = None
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
