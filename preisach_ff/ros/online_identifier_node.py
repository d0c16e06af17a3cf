"""
ROS 2 node ``online_identifier``: refits the compensator's model from the running loop.

Takes ``commands`` (``std_msgs/Float64MultiArray``, the stamp in the layout
label) and ``output`` (``sensor_msgs/JointState``, stamped with the command's
stamp), pairs them by stamp and keeps the newest ``window`` s of one channel
(:class:`~preisach_ff.experiment.online_identifier.OnlineIdentifier`).  Every
``period`` s of samples it refits with the running model as prior; a refit that
predicts the newest ``period`` s better than the running model by ``margin`` is
written to ``out_dir`` and, with ``apply``, set on the compensator (parameter
``compensator``, default ``/compensator``) with one ``set_parameters_atomically``
of its model keys: the compensator's live swap, bumpless (nothing else is
touched).  The running model comes from the compensator's ``~/model``
announcements (``/compensator/model``), so a swap by someone else (``ros2 param
load``) is the prior of the next refit.

Real time: the refit (about 0.3 s of a core at mesh 40 on a 20 s window) runs
in a worker *process* (``concurrent.futures.ProcessPoolExecutor``, spawned), so
neither its time nor the interpreter lock delays this node's executor -- nor,
in the test bench, the plant and the recorder that share it.  The worker runs at
``niceness`` (default 19): on a busy machine its start-up (imports, kernel
compilation: about 2 s of a core) and its refits take only the CPU the loop's
processes leave (at nice 0, under a load of 7 on 2 cores, the loop stalled for
1.4 s and lost 440 samples during the first refit).  In the test bench
(``test_bench --identifier``, ``closed_loop.launch.py identifier:=true``) the node
takes the commands and outputs the plant handles as they pass (no second DDS
copy of the 1 kHz streams, which a separate process would pay); alone it
subscribes to both.

``/diagnostics`` (1 Hz): ``samples``, ``refits``, ``swaps``, ``last_refit_s``,
``running_error``, ``candidate_error``, ``refit_busy``, and its CPU: ``cpu_s``
(this node's callbacks in its thread plus the worker process, its start-up
included, up to the last refit) and ``cpu_cores`` (per second since the first
sample).  Parameters are those of
``schema.SCHEMAS['online_identifier']``, all read-only: ``apply``, ``period``,
``window``, ``margin``, ``out_dir``, ``compensator``, ``channel``, ``niceness``.
"""

import collections
import concurrent.futures
import json
import multiprocessing
import os
import time

from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from . import params, runtime
from ..experiment import contract, schema
from ..experiment.online_identifier import OnlineIdentifier
from ..io import cdr
from .health import Diagnostics

__all__ = ['OnlineIdentifierNode', 'main']

#: Most commands waiting for their output.
_PENDING = 10000
#: Seconds between two looks whether a refit is due or done.
_POLL_S = 0.2


def _lower_priority(niceness):
    """Make this (worker) process at least ``niceness`` nice (the loop's CPU comes first)."""
    os.nice(max(0, niceness - os.nice(0)))


def _refit(identifier, window, compensator):
    """Run one refit (in the worker process); return it, the identifier, the worker's CPU."""
    refit = identifier.refit(window, compensator)
    return identifier, refit, time.process_time()


class OnlineIdentifierNode(Node):
    """The online identifier behind ROS topics (see the module docstring)."""

    NODE_NAME = 'online_identifier'

    def __init__(self, subscribe=True, **kwargs):
        super().__init__(self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        params.declare(self, 'online_identifier')
        self._values = schema.validate('online_identifier', {
            p.name: params.python_value(self.get_parameter(p.name).value)
            for p in schema.SCHEMAS['online_identifier']})
        self.identifier = None
        self._compensator = None
        self._commands = collections.OrderedDict()
        self._batch = ([], [], [])
        self._channel_index = 0
        self._first_ns = None
        self._samples = 0
        self._future = None
        self._cpu_here = self._cpu_worker = 0.0
        self._since = None
        self._pool = concurrent.futures.ProcessPoolExecutor(
            1, mp_context=multiprocessing.get_context('spawn'), initializer=_lower_priority,
            initargs=(self._values['niceness'],))
        target = self._values['compensator'].rstrip('/')
        self._client = self.create_client(SetParametersAtomically,
                                          f'{target}/set_parameters_atomically')
        self.create_subscription(String, f'{target}/model', self._on_model, QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        if subscribe:
            self.create_subscription(Float64MultiArray, contract.TOPICS['commands'].name,
                                     self.take_commands, runtime.qos('reliable', 1000),
                                     raw=True)
            self.create_subscription(JointState, contract.TOPICS['output'].name,
                                     self.take_output, runtime.qos('reliable', 1000), raw=True)
        self.create_timer(_POLL_S, self._poll)
        self._last = None
        self._diagnostics = Diagnostics(self, self._report)
        self.get_logger().info(
            f'identifying {target}: every {self._values["period"]:g} s on the newest '
            f'{self._values["window"]:g} s, margin {self._values["margin"]:g}, '
            f'{"applying" if self._values["apply"] else "candidates only"}, files in '
            f'{self._values["out_dir"]}')

    # ------------------------------------------------------------------ the running model
    def _on_model(self, msg):
        """Take the compensator's running model (its model keys) from an announcement."""
        doc = json.loads(msg.data)
        channels = list(doc['channels'])
        values = {'channels': channels}
        for name, keys in doc['channels'].items():
            for key, value in keys.items():
                if key != 'digest':
                    values[f'{name}.{key}' if len(channels) > 1 else key] = value
        self._compensator = schema.validate('compensator', values)
        if self.identifier is None:
            rate = 1000.0
            self.identifier = OnlineIdentifier(self._values, self._compensator, rate)
            self._channel_index = channels.index(self.identifier.channel)

    # ------------------------------------------------------------------ samples
    def take_commands(self, data):
        """Take a serialized command (also handed over in the test bench)."""
        start = time.thread_time()
        try:
            stamp, values = cdr.decode_commands(data)
        except cdr.CdrError:
            return
        if stamp is None or self._channel_index >= len(values):
            return
        self._commands[stamp] = float(values[self._channel_index])
        if len(self._commands) > _PENDING:
            self._commands.popitem(last=False)
        self._cpu_here += time.thread_time() - start

    def take_output(self, data):
        """Take a serialized output and pair it with its command by stamp."""
        if self.identifier is None:
            return
        start = time.thread_time()
        codec = getattr(self, '_codec', None)
        if codec is None:
            codec = self._codec = cdr.JointStateCodec(self._compensator['channels'])
        decoded = codec.decode(data)
        if decoded is None:
            return
        stamp, y = decoded
        u = self._commands.pop(stamp, None)
        if u is None:
            return
        if self._first_ns is None:
            self._first_ns = stamp
        t, us, ys = self._batch
        t.append((stamp - self._first_ns) * 1e-9)
        us.append(u)
        ys.append(float(y[self._channel_index]))
        self._samples += 1
        self._cpu_here += time.thread_time() - start

    # ------------------------------------------------------------------ refits
    def _poll(self):
        """Hand the batch to the window; start a due refit; apply a finished one."""
        if self.identifier is None:
            return
        start = time.thread_time()
        if self._since is None and self._samples:
            self._since = time.monotonic()
        self._poll_once()
        self._cpu_here += time.thread_time() - start

    def _poll_once(self):
        t, us, ys = self._batch
        if t:
            self.identifier.add(t, us, ys)
            self._batch = ([], [], [])
        if self._future is not None and self._future.done():
            self._finish(self._future)
            self._future = None
        if self._future is None and self.identifier.due:
            self.identifier._next = self.identifier.window()[0][-1] + self._values['period']
            self._future = self._pool.submit(_refit, self.identifier,
                                             self.identifier.window(), self._compensator)

    def _finish(self, future):
        try:
            worker, refit, self._cpu_worker = future.result()
        except Exception as err:  # noqa: B902  (the worker's error, reported)
            self.get_logger().error(f'refit failed: {err}')
            return
        self.identifier.refits.append(refit)
        self.identifier._warm = worker._warm
        self._last = refit
        self.get_logger().info(f'refit {refit.number}: {refit.note} ({refit.wall_s:.2f} s)')
        if refit.swap:
            self.identifier.swaps += 1
            request = SetParametersAtomically.Request(parameters=[
                ParameterMsg(name=k, value=Parameter(k, value=v).get_parameter_value())
                for k, v in refit.keys.items()])
            self._client.call_async(request).add_done_callback(self._swapped)

    def _swapped(self, future):
        result = future.result()
        if result is None or not result.result.successful:
            self.get_logger().warning('the compensator refused the refit: '
                                      f'{None if result is None else result.result.reason}')
        else:
            self.get_logger().info('the compensator took the refit')

    def _report(self):
        last = self._last
        cpu = self._cpu_here + self._cpu_worker
        running = 0.0 if self._since is None else time.monotonic() - self._since
        values = {'samples': self._samples, 'cpu_s': cpu,
                  'cpu_cores': cpu / running if running > 0.0 else 0.0,
                  'refits': 0 if self.identifier is None else len(self.identifier.refits),
                  'swaps': 0 if self.identifier is None else self.identifier.swaps,
                  'refit_busy': self._future is not None,
                  'last_refit_s': 0.0 if last is None else last.wall_s,
                  'running_error': 0.0 if last is None or last.running_error is None
                  else last.running_error,
                  'candidate_error': 0.0 if last is None or last.candidate_error is None
                  else last.candidate_error}
        return f'{values["refits"]} refits, {values["swaps"]} swaps', values, False

    def destroy_node(self):
        """Stop the worker process, then destroy the node."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()


def main(args=None):
    """Run the online identifier node; exit status 2 on a bad parameter."""
    return runtime.run_node(OnlineIdentifierNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
