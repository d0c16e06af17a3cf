"""
ROS 2 node ``recorder``: record topics to an MCAP file as rosbag2 would.

Executable ``recorder``.  Subscribes to each of its ``topics`` once a publisher offers
it, stores the messages as received (raw CDR, the publishers' QoS in the channel
metadata) with the run's parameters file as metadata record ``preisach_ff``, counts the
samples missing from each run topic's stamp grid on ``/diagnostics``, and finalizes the
file on SIGINT or SIGTERM (status 0) once every loop node's final report is in (at
most 1 s; its open chunk is written every second).  An output that cannot be
written exits with status 1.

Topics, loss counting, ``names: first`` and final reports: ``docs/nodes.md``; the
parameters (listed by ``--help``): ``docs/configuration.md``.
"""

import importlib
import os
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from ..experiment.contract import DIAGNOSTICS, METADATA_NAME, NAMES_METADATA, TOPICS
from ..experiment.pairing import StampGrid
from ..experiment.schema import ConfigError
from ..io.cdr import command_stamp_ns, header_stamp_ns, NamesOnce
from ..io.recording import experiment_metadata, McapWriter
from . import params, runtime
from .health import Diagnostics, is_final, matched_counts, PUBLISHERS
from .runtime import LIVENESS, SPIN_TIMEOUT_S

#: Seconds between two looks at the ROS graph for topics not subscribed yet.
POLL_PERIOD = 0.2

#: Seconds between two writes of the open chunk (the most a SIGKILL loses).
FLUSH_PERIOD = 1.0

#: Longest wait (s) at the end of a run for the loop nodes' final ``/diagnostics``.
FINAL_REPORT_WAIT_S = 3.0
#: Longest wait (s) for them once the recorder is asked to stop (they stop too).
STOP_REPORT_WAIT_S = 1.0
#: The read-only parameter naming the topics taken in the process (:meth:`RecorderNode.tap`).
IN_PROCESS = 'recorded_in_process'

#: The run's topics (recorded names) whose samples lie on a stamp grid.
STAMPED = {TOPICS[role].recorded for role in ('reference', 'state', 'output')}
COMMANDS = TOPICS['commands'].recorded


def import_message(type_name):
    """Return the message class for ``'pkg/msg/Type'``."""
    package, namespace, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def subscription_qos(offered, depth):
    """
    Return the subscription QoS for publishers offering ``offered`` profiles.

    Reliable (best effort if any publisher is), transient local if every publisher is,
    keep last ``depth``.
    """
    reliable = all(p.reliability != ReliabilityPolicy.BEST_EFFORT for p in offered)
    latched = bool(offered) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """
    Node ``recorder`` writing its topics to an MCAP file.

    Raises
    ------
    OSError
        If the output file cannot be created.
    ConfigError
        For invalid parameters.

    """

    NODE_NAME = 'recorder'
    #: Exit status of the recorder for a bad parameter or an output it cannot create.
    EXIT_BAD_PARAMETER = 1

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        #: Held around every use of the MCAP writer: a tap may be called from a thread of
        #: another node (the reference generator publishes from its own).
        self._lock = threading.Lock()
        self._warned = set()
        self.grids = {}
        #: ``{node: {key: value}}``: the latest ``/diagnostics`` of every loop node recorded.
        self.loop_reports = {}
        #: Topics recorded through :meth:`tap` (no subscription on the graph).
        self.in_process = []
        try:
            values = params.load(self, self.NODE_NAME)
            self._depth = values['queue_depth']
            self._pending = {}
            for topic in values['topics']:
                try:
                    self._pending.setdefault(self.resolve_topic_name(topic), topic)
                except Exception as err:  # rclpy's RCLError
                    raise ConfigError(self.NODE_NAME, 'topics',
                                      f"invalid topic name '{topic}': {err}") from None
            experiment = values['experiment']
            metadata = experiment_metadata(experiment) if experiment else None
            files = [f for f in values['experiment_files'] if f]
            if metadata and files:      # the user's files, not a launch's scratch file
                metadata.update(zip(('config_path', 'model_path'), files))
            self._recorder = McapWriter(values['output'], chunk_size=values['chunk_size'],
                                        compression=values['compression'])
            if metadata:
                self._recorder.add_metadata(METADATA_NAME, metadata)
            self._names_once = values['names'] == 'first'
            if self._names_once:
                self._recorder.add_metadata(NAMES_METADATA, {
                    topic: 'first' for topic in sorted(STAMPED & set(self._pending))})
        except BaseException:
            self.destroy_node()
            raise
        LIVENESS.finalizers.append(self.close)
        self.get_logger().info(f'recording to {os.path.abspath(self._recorder.path)}')
        self._timeout_ns = values['stamp_timeout'] * 1e9
        self._diagnostics = Diagnostics(self, self._report)
        self.create_timer(FLUSH_PERIOD, self._flush)
        self._timer = self.create_timer(POLL_PERIOD, self._poll_graph)
        self._poll_graph()

    @property
    def path(self):
        """Return the path of the MCAP file."""
        return self._recorder.path

    @property
    def counts(self):
        """Return the number of messages recorded per topic."""
        return self._recorder.counts

    def _warn_once(self, key, text):
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _add_channel(self, topic):
        """
        Add ``topic``'s channel with the type and QoS its publishers offer.

        Returns ``(message type, publishers' QoS profiles)``; None (warned once)
        while the graph shows no publisher, publishers that disagree on the
        type, or a type that cannot be recorded.
        """
        publishers = self.get_publishers_info_by_topic(topic)
        types = sorted({p.topic_type for p in publishers})
        if not types:
            return None
        if len(types) > 1:
            self._warn_once(topic, f'not recording {topic} yet: publishers disagree on '
                            f'its type ({", ".join(types)})')
            return None
        try:
            msg_type = import_message(types[0])
            with self._lock:
                self._recorder.add_channel(
                    topic, types[0], qos=[p.qos_profile for p in publishers],
                    type_hash=str(publishers[0].topic_type_hash))
        except (ImportError, AttributeError, LookupError, ValueError) as err:
            self._warn_once(topic, f'cannot record {topic} ({types[0]}): {err}')
            return None
        self.get_logger().info(f'recording {topic} ({types[0]})' + (
            ' in the process: handed over, no subscription on the graph'
            if topic in self.in_process else ''))
        return msg_type, [p.qos_profile for p in publishers]

    def _poll_graph(self):
        for topic in list(self._pending):
            added = self._add_channel(topic)
            if added is None:
                continue
            del self._pending[topic]
            msg_type, offered = added
            self.create_subscription(
                msg_type, topic, self._callback(topic),
                subscription_qos(offered, self._depth), raw=True)
        if not self._pending:
            self._timer.cancel()

    def _callback(self, topic):
        """Return the subscription callback for ``topic``: write, count missing stamps."""
        lock, now = self._lock, time.time_ns
        writer = self._recorder

        def write(*args):
            with lock:
                writer.write(*args)
        if topic == DIAGNOSTICS:
            def on_report(data):
                write(topic, data, now())
                self._keep_report(data)
            return on_report
        if topic not in STAMPED and topic != COMMANDS:
            return lambda data: write(topic, data, now())
        grid = self.grids[topic] = StampGrid(timeout_ns=self._timeout_ns)
        observe, lost = grid.observe, self._diagnostics.lost
        # late: a step beyond stamp_timeout whose sample came that late waited in the queue,
        # which dropped the ones before it (lost, not a pause; StampGrid)
        if topic == COMMANDS:
            def on_message(data):
                received = now()
                write(topic, data, received)
                stamp_ns = command_stamp_ns(data)
                if stamp_ns is not None and observe(stamp_ns, received - stamp_ns):
                    lost()
            return on_message

        once = NamesOnce() if self._names_once else None

        def on_stamped(data):   # the header stamp read once: the publish time and the grid's
            stamp_ns = header_stamp_ns(data)
            received = now()
            write(topic, data if once is None else once(data), received, stamp_ns or received)
            if stamp_ns is not None and observe(stamp_ns, received - stamp_ns):
                lost()
        return on_stamped

    def tap(self, topic):
        """
        Return a function recording ``topic``'s messages handed over in the process, or None.

        For nodes composed with the recorder (:mod:`preisach_ff.ros.test_bench`):
        a message the process publishes, or takes from its own subscription, is
        recorded as it passes (raw CDR, logged at that time), without a second
        subscription delivering it again; loss counting is the same.  None when
        ``topic`` is not one of the recorder's topics.
        """
        topic = self.resolve_topic_name(topic)
        if self._pending.pop(topic, None) is None:
            return None
        self.in_process.append(topic)
        on_message, added = self._callback(topic), False

        def record(data):
            nonlocal added
            added = added or self._add_channel(topic) is not None
            if added:
                on_message(data)
        return record

    def _keep_report(self, data):
        """Keep the latest report of each loop node (a status with ``stream``)."""
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except RuntimeError:      # not a DiagnosticArray: recorded all the same
            return
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'stream' in values:
                self.loop_reports[status.hardware_id] = values

    def missing_final_reports(self):
        """
        Return the loop nodes whose latest report is not final yet (sorted).

        Final: :func:`~preisach_ff.ros.health.is_final`, against the last stamp recorded
        of each topic the node takes (``publishers.<topic>``) that has a stamp grid here.
        """
        missing = []
        for node, values in self.loop_reports.items():
            stamps = [self.grids[t].last_ns for t in (k[len(PUBLISHERS):] for k in values
                                                      if k.startswith(PUBLISHERS))
                      if t in self.grids and self.grids[t].last_ns is not None]
            if not is_final(values, max(stamps) if stamps else None):
                missing.append(node)
        return sorted(missing)

    def final_reports_expired(self, waited_s):
        """Log the nodes without a final report after ``waited_s``; return whether any."""
        missing = self.missing_final_reports()
        if missing:
            self.get_logger().warning(
                f'closing without the final /diagnostics of {", ".join(missing)} after '
                f'{waited_s:.1f} s: the recording holds their last report before it')
        return bool(missing)

    def await_final_reports(self, executor, timeout=FINAL_REPORT_WAIT_S):
        """Spin ``executor`` until every loop node's final report is in, at most ``timeout``."""
        started = time.monotonic()
        while self.missing_final_reports() and time.monotonic() - started < timeout:
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            LIVENESS.beat()
        self.final_reports_expired(time.monotonic() - started)

    def describe_taps(self):
        """
        Declare the read-only parameter ``recorded_in_process``: the topics :meth:`tap` took.

        The graph shows no subscription for them (``ros2 node info /recorder``,
        ``ros2 topic info -v``); ``ros2 param get /recorder recorded_in_process``
        names them (the test bench declares it once its taps are made).
        """
        from rcl_interfaces.msg import ParameterDescriptor, ParameterType
        self.declare_parameter(IN_PROCESS, list(self.in_process) or [''], ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
            description='topics recorded in the process, handed over by the nodes composed '
            'with this recorder (test_bench): no subscription of this node on the graph, so '
            'ros2 node info and ros2 topic info -v do not list them'))

    def settled(self):
        """
        Whether every topic offered on the graph is subscribed and matched to its publishers.

        A start condition of the test bench (:mod:`preisach_ff.ros.test_bench`).
        """
        if any(self.count_publishers(topic) for topic in self._pending):
            return False
        return all(sub.get_publisher_count() >= max(1, self.count_publishers(sub.topic_name))
                   for sub in self.subscriptions)

    def report(self):
        """
        Return ``{key: count}``: ``recorded.<topic>`` and ``lost.<topic>``.

        With taps (:meth:`tap`), also ``recorded_in_process``: the topics taken
        in the process, which the graph shows without this node's subscription.
        """
        out = {f'recorded.{t}': n for t, n in self._recorder.counts.items()}
        out.update((f'lost.{t}', g.lost) for t, g in self.grids.items())
        if self.in_process:
            out['recorded_in_process'] = ', '.join(self.in_process)
        return out

    def _report(self):
        """Return ``(message, values, warn)`` for :class:`~.health.Diagnostics`."""
        values = dict(self.report(), **matched_counts(self.subscriptions),
                      **{PUBLISHERS + topic: 0 for topic in self._pending})
        lost = sum(v for k, v in values.items() if k.startswith('lost'))
        return f'{sum(self._recorder.counts.values())} recorded, {lost} lost', values, False

    def _flush(self):
        with self._lock:
            if not self._recorder.closed:
                self._recorder.flush()

    def close(self):
        """Finalize the MCAP file; idempotent."""
        recorder = getattr(self, '_recorder', None)
        if recorder is None or recorder.closed:
            return
        # a writer stuck with the lock (the liveness watch finalizes a stuck process) waits
        # no longer than a second
        locked = self._lock.acquire(timeout=1.0)
        try:
            recorder.close()
        finally:
            if locked:
                self._lock.release()
        counts = ', '.join(f'{t}: {n}' for t, n in recorder.counts.items()) or 'no topics'
        lost = ', '.join(f'{k} {v}' for k, v in self.report().items()
                         if k.startswith('lost'))
        counts += f'; {lost}' if lost else ''
        # After a shutdown the node's logger cannot publish to /rosout any more.
        logger = self.get_logger() if self.context.ok() else get_logger('preisach_ff.recorder')
        logger.info(f'wrote {recorder.path} ({counts})')

    def discard(self):
        """
        Close and remove the file: the process could not start (nothing recorded).

        E.g. the test bench, when another of its nodes has a bad parameter: no
        empty ``run-<time>.mcap`` is left behind.
        """
        recorder = getattr(self, '_recorder', None)
        if recorder is None or recorder.closed:
            return
        recorder.close()
        try:
            os.remove(recorder.path)
        except OSError:
            pass

    def destroy_node(self):
        """Finalize the file, then destroy the node."""
        self.close()
        return super().destroy_node()


def drain(executor, node):
    """
    Record the messages queued in the middleware: spin until a wait brings none.

    At most ``queue_depth`` per subscription (what the queues can hold), so
    that publishers still running cannot keep it going.
    """
    for _ in range(node.get_parameter('queue_depth').value * len(list(node.subscriptions)) + 1):
        before = sum(node.counts.values())
        executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
        LIVENESS.beat()
        if sum(node.counts.values()) == before:
            return


def finish(executor, node):
    """Record what is queued, wait for the loop nodes' final reports, record what came."""
    drain(executor, node)
    node.await_final_reports(executor, STOP_REPORT_WAIT_S)
    drain(executor, node)


def main(args=None):
    """
    Run the recorder until SIGINT/SIGTERM; return the exit status (1 if it cannot start).

    A signal only stops the spin loop (:class:`~preisach_ff.ros.runtime.StopSignals`):
    the messages still queued in the middleware are recorded (:func:`drain`), the loop
    nodes' final reports awaited (:meth:`RecorderNode.await_final_reports`), the file
    finalized, and only then is rclpy shut down.
    """
    return runtime.run_node(RecorderNode, args, before_stop=finish)


if __name__ == '__main__':
    sys.exit(main())
