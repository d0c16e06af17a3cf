"""
ROS 2 node ``online_identifier``: keeps the compensator's models current from the running loop.

Pairs ``commands`` and ``output`` by stamp and hands them to
:class:`~preisach_ff.experiment.online_identifier.OnlineIdentifier`: every followed
channel has its own recursive estimate and refits; a candidate better than the running
model is written to ``out_dir`` and, with ``apply``, swapped into the compensator with one
``set_parameters_atomically`` of that channel's model keys.  The refits run in worker
processes within ``cpu_budget`` of a core.  Topics, scheduling, CPU and ``/diagnostics``:
docs/nodes.md; the method: docs/keeping_current.md; parameters:
``schema.SCHEMAS['online_identifier']``.
"""

import concurrent.futures
import json
import math
import multiprocessing
import os
import time

import numpy as np
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from . import params, runtime
from ..experiment import contract, schema
from ..experiment.online_identifier import OnlineIdentifier, refit_channel
from ..io import cdr, parent_death
from .health import Diagnostics

__all__ = ['OnlineIdentifierNode', 'main', 'PER_CHANNEL', 'worker_pool', 'stop_pool']

#: Most commands waiting for their output.
_PENDING = 10000
#: Seconds between two looks whether a refit is due or done.
_POLL_S = 0.2
#: Up to this many channels ``/diagnostics`` lists each; above, a summary.
PER_CHANNEL = 8


def _start_worker(niceness, parent):
    """
    Make this worker process end with the node, at least ``niceness`` nice, one BLAS thread.

    ``parent``: the node's pid.  The parent-death signal
    (:func:`~preisach_ff.io.parent_death.die_with_parent`, SIGTERM) ends the worker
    when the node's process dies without shutting the pool down (SIGKILL, a crash);
    the pool starts its workers from the node's executor thread, which lives as
    long as the node.
    """
    from threadpoolctl import threadpool_limits
    parent_death.die_with_parent(parent=parent)
    os.nice(max(0, niceness - os.nice(0)))
    threadpool_limits(limits=1, user_api='blas')


def worker_pool(workers, niceness):
    """Return the refits' pool: ``workers`` spawned processes that end with this one."""
    return concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context('spawn'), initializer=_start_worker,
        initargs=(niceness, os.getpid()))


def stop_pool(pool):
    """
    Stop the refits' pool now: its workers terminated, a refit under way dropped.

    Then its queues are released before the node's process ends: a pool only told
    to shut down (``wait=False``) left its queues' semaphores to the exit handlers
    the node's ``os._exit`` skips, and ``multiprocessing``'s resource tracker printed
    ``There appear to be 5 leaked semaphore objects`` after every run.  The workers
    are the executor's ``_processes`` (what ``terminate_workers`` of Python 3.14 ends).
    """
    for process in list((getattr(pool, '_processes', None) or {}).values()):
        process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _refit(*args):
    """Run one channel's refit (in a worker process); return it and the worker's CPU."""
    state, refit = refit_channel(*args)
    return state, refit, os.getpid(), time.process_time()


class OnlineIdentifierNode(Node):
    """The online identifier behind ROS topics (see the module docstring)."""

    NODE_NAME = 'online_identifier'

    def __init__(self, subscribe=True, **kwargs):
        super().__init__(self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        params.declare(self, 'online_identifier')
        self._values = schema.validate('online_identifier', params.read(
            self, 'online_identifier'))
        self.identifier = None
        self._compensator = None
        self._commands = {}
        self._batch = ([], [], [])
        self._columns = None
        self._first_ns = None
        self._samples = 0
        self._futures = {}
        self._cpu_here = 0.0
        self._cpu_workers = {}
        self._since = None
        workers = max(1, math.ceil(self._values['cpu_budget']))
        self._pool = worker_pool(workers, self._values['niceness'])
        self.workers = workers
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
        self._diagnostics = Diagnostics(self, self._report)
        v = self._values
        followed = ', '.join(c for c in v['channels'] if c) or 'every channel'
        self.get_logger().info(
            f'identifying {target} ({followed}): every {v["period"]:g} s, forgetting '
            f'{v["forgetting_time"]:g} s, judged on '
            f'{v["window"]:g} s with margin {v["margin"]:g}, within {v["cpu_budget"]:g} of a '
            f'core ({workers} worker{"s" if workers > 1 else ""}), '
            f'{"applying" if v["apply"] else "candidates only"}, files in {v["out_dir"]}')

    # ------------------------------------------------------------------ the running model
    def _on_model(self, msg):
        """
        Take the compensator's running models (their keys) from an announcement.

        The keys are the compensator's, checked there: they are taken as they come
        (with the schema's defaults for the rest), not validated again -- at 468
        channels that took 1.7 s of this thread per announcement, i.e. per swap.
        """
        doc = json.loads(msg.data)
        channels = list(doc['channels'])
        values = dict(schema.defaults('compensator'), channels=channels)
        for name, keys in doc['channels'].items():
            for key, value in keys.items():
                if key != 'digest':
                    values[f'{name}.{key}' if len(channels) > 1 else key] = value
        self._spans = {name: float(keys['output_range'][1] - keys['output_range'][0])
                       for name, keys in doc['channels'].items()}
        self._compensator = values
        if self.identifier is None:
            try:
                self.identifier = OnlineIdentifier(self._values, self._compensator, 1000.0)
            except schema.ConfigError as err:
                self.get_logger().error(str(err))
                return
            self._columns = np.array(self.identifier.columns)
            self.get_logger().info(
                f'following {len(self.identifier.channels)} channel(s), estimates on mesh '
                f'{self.identifier.values["_mesh"]}, every {self.identifier.decimation}. '
                'sample kept')
        else:
            self.identifier.compensator = self._compensator

    # ------------------------------------------------------------------ samples
    def take_commands(self, data):
        """Take a serialized command (also handed over in the test bench)."""
        if self._columns is None:
            return
        start = time.thread_time()
        try:
            stamp, values = cdr.decode_commands(data)
        except cdr.CdrError:
            return
        if stamp is None or len(values) <= self._columns.max():
            return
        self._commands[stamp] = np.asarray(values)[self._columns]
        if len(self._commands) > _PENDING:
            self._commands.pop(next(iter(self._commands)))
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
        ys.append(np.asarray(y)[self._columns])
        self._samples += 1
        self._cpu_here += time.thread_time() - start

    # ------------------------------------------------------------------ refits
    def _poll(self):
        """Hand the batch over; apply finished refits; start due ones within the budget."""
        if self.identifier is None:
            return
        start = time.thread_time()
        if self._since is None and self._samples:
            self._since = time.monotonic()
        self._poll_once()
        self._cpu_here += time.thread_time() - start

    def cpu_workers(self):
        """Return the workers' CPU seconds so far (as they reported it)."""
        return sum(self._cpu_workers.values())

    def _poll_once(self):
        t, us, ys = self._batch
        if t:
            self.identifier.add(t, np.array(us), np.array(ys))
            self._batch = ([], [], [])
        for name, future in list(self._futures.items()):
            if future.done():
                del self._futures[name]
                self._finish(future)
        if self._since is None:
            return
        # the budget is the identifier's whole: its callbacks here (at 468 channels about
        # a tenth of a core of taking samples) and the workers' refits
        allowed = self._values['cpu_budget'] * (time.monotonic() - self._since) \
            - self._cpu_here
        for name in self.identifier.priority():
            if len(self._futures) >= self.workers or self.cpu_workers() > allowed:
                break
            if name not in self._futures:
                self._futures[name] = self._pool.submit(_refit,
                                                        *self.identifier.prepare(name))

    def _finish(self, future):
        try:
            state, refit, pid, cpu = future.result()
        except Exception as err:  # noqa: B902  (the worker's error, reported)
            self.get_logger().error(f'refit failed: {err}')
            return
        self._cpu_workers[pid] = cpu
        refit = self.identifier.finish(state, refit)
        level = self.get_logger().info if refit.swap or len(self.identifier.channels) <= \
            PER_CHANNEL else self.get_logger().debug
        level(f'refit {refit.number} of {refit.channel}: {refit.note} ({refit.wall_s:.2f} s)')
        if refit.swap:
            request = SetParametersAtomically.Request(parameters=[
                ParameterMsg(name=k, value=Parameter(k, value=v).get_parameter_value())
                for k, v in refit.keys.items()])
            self._client.call_async(request).add_done_callback(
                lambda f, name=refit.channel: self._swapped(f, name))

    def _swapped(self, future, name):
        result = future.result()
        if result is None or not result.result.successful:
            self.get_logger().warning(f'the compensator refused the refit of {name}: '
                                      f'{None if result is None else result.result.reason}')
        else:
            self.get_logger().info(f'the compensator took the refit of {name}')

    def _report(self):
        ident = self.identifier
        cpu = self._cpu_here + self.cpu_workers()
        running = 0.0 if self._since is None else time.monotonic() - self._since
        values = {'samples': self._samples, 'cpu_s': cpu,
                  'cpu_cores': cpu / running if running > 0.0 else 0.0,
                  'cpu_budget': self._values['cpu_budget'],
                  'channels': 0 if ident is None else len(ident.channels),
                  'refits': 0 if ident is None else len(ident.refits),
                  'swaps': 0 if ident is None else ident.swaps,
                  'refit_busy': len(self._futures)}
        if ident is None:
            return 'waiting for the compensator\'s model', values, False
        states = ident.states
        worst, error, warn = '', 0.0, False
        for name, s in states.items():
            if s.running_error is None:
                continue
            warn |= s.running_error > self._values['warn_error'] * self._spans[name]
            if s.running_error >= error:
                worst, error = name, s.running_error
        values.update(running_error=error, worst_channel=worst)
        if len(states) <= PER_CHANNEL:
            for name, s in states.items():
                values.update({f'{name}.last_refit_t': _num(s.last_refit_t),
                               f'{name}.running_error': _num(s.running_error),
                               f'{name}.candidate_error': _num(s.candidate_error),
                               f'{name}.swaps': s.swaps})
        else:
            refitted = [s.last_refit_t for s in states.values() if s.last_refit_t is not None]
            values.update(never_refitted=len(states) - len(refitted),
                          oldest_refit_t=min(refitted) if refitted else 0.0)
        message = (f'{values["refits"]} refits, {values["swaps"]} swaps over '
                   f'{values["channels"]} channel(s)')
        if warn:
            message += (f'; {worst}\'s running model misses by {error:.3g} (above '
                        f'warn_error {self._values["warn_error"]:g} of its output range)')
        return message, values, warn

    def destroy_node(self):
        """Stop the worker processes, write ``report.json``, then destroy the node."""
        stop_pool(self._pool)
        if self.identifier is not None:
            self.identifier.close()
        return super().destroy_node()


def _num(value):
    return math.nan if value is None else float(value)


def main(args=None):
    """Run the online identifier node; exit status 2 on a bad parameter."""
    return runtime.run_node(OnlineIdentifierNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
