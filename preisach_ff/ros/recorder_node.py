"""
ROS 2 node ``recorder``: record topics to an MCAP file as rosbag2 would.

The node may start before the publishers: a timer polls the ROS graph and subscribes
to each configured topic once a publisher offers it, with the type the publisher
announces.  Messages are stored as received (raw CDR), with the publishers' offered QoS
in the channel metadata.  ``log_time`` is the receive time; ``publish_time`` is the
``std_msgs/Header`` stamp for types that start with one, else the receive time.

Parameters (all read-only): ``topics`` (string array), ``output`` (file or directory,
default ``.``: ``./run-<UTC time>.mcap``), ``chunk_size`` (bytes, >= 1024) and
``compression`` (``zstd``, ``lz4`` or ``none``).  The file is finalized on SIGINT,
SIGTERM and node shutdown; after SIGKILL only the chunk being filled is lost.
An output that cannot be written is reported on one error line and exits with status 1.
"""

import importlib
import os
import signal
import sys
import threading
import time

from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ..experiment.contract import DIAGNOSTICS, METADATA_NAME, TOPICS
from ..io.mcap_writer import COMPRESSIONS, McapRecorder
from ..io.runfile import experiment_metadata
from .runtime import help_requested, print_help

#: Topics recorded by default (relative names resolve in the node's namespace).
DEFAULT_TOPICS = [t.recorded.lstrip('/') for t in TOPICS.values()] + [DIAGNOSTICS]

#: Seconds between two looks at the ROS graph for topics not subscribed yet.
POLL_PERIOD = 0.2

#: History depth of the subscriptions (1 s of messages at 1 kHz).
QUEUE_DEPTH = 1000

#: Messages a callback takes at most beyond the one it was called with.
BATCH = 100


def import_message(type_name):
    """Return the message class for ``'pkg/msg/Type'``."""
    package, namespace, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def subscription_qos(offered):
    """
    Return the subscription QoS for publishers offering ``offered`` profiles.

    Reliable (best effort if any publisher is), transient local if every publisher is,
    keep last :data:`QUEUE_DEPTH`.
    """
    reliable = all(p.reliability != ReliabilityPolicy.BEST_EFFORT for p in offered)
    latched = bool(offered) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """
    Node ``recorder`` writing its topics to an MCAP file.

    Raises
    ------
    OSError
        If the output file cannot be created.
    ValueError
        For invalid parameters.

    """

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self._warned = set()
        self._subscribed = []
        try:
            self._declare_parameters()
            self._pending = {}
            for topic in self.get_parameter('topics').value:
                try:
                    self._pending.setdefault(self.resolve_topic_name(topic), topic)
                except Exception as err:  # rclpy's RCLError
                    raise ValueError(f"invalid topic name '{topic}': {err}") from None
            compression = self.get_parameter('compression').value
            if compression not in COMPRESSIONS:
                raise ValueError(f'parameter compression must be one of '
                                 f"{sorted(COMPRESSIONS)}, not '{compression}'")
            experiment = self.get_parameter('experiment').value
            metadata = experiment_metadata(experiment) if experiment else None
            self._recorder = McapRecorder(self.get_parameter('output').value,
                                          chunk_size=self.get_parameter('chunk_size').value,
                                          compression=compression)
            if metadata:
                self._recorder.add_metadata(METADATA_NAME, metadata)
        except BaseException:
            self.destroy_node()
            raise
        self.get_logger().info(f'recording to {os.path.abspath(self._recorder.path)}')
        self._timer = self.create_timer(POLL_PERIOD, self._poll_graph)
        self._poll_graph()

    def _declare_parameters(self):
        self.declare_parameter('topics', list(DEFAULT_TOPICS), ParameterDescriptor(
            description='Topics to record; each is subscribed once a publisher appears.',
            read_only=True))
        self.declare_parameter('output', '.', ParameterDescriptor(
            description='MCAP file, or directory for a new run-<UTC time>.mcap.',
            read_only=True))
        self.declare_parameter('chunk_size', 1024 * 1024, ParameterDescriptor(
            description='Uncompressed MCAP chunk size in bytes (lost on SIGKILL at most).',
            read_only=True,
            integer_range=[IntegerRange(from_value=1024, to_value=2**31 - 1, step=1)]))
        self.declare_parameter('experiment', '', ParameterDescriptor(
            description='Parameters file of the recorded run, stored as the MCAP metadata '
            "record 'preisach_ff' (for preisach-ff analyze); empty for none.",
            read_only=True))
        self.declare_parameter('compression', 'zstd', ParameterDescriptor(
            description='Chunk compression.', read_only=True,
            additional_constraints="one of 'zstd', 'lz4', 'none'"))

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

    def _poll_graph(self):
        for topic in list(self._pending):
            publishers = self.get_publishers_info_by_topic(topic)
            types = sorted({p.topic_type for p in publishers})
            if not types:
                continue
            if len(types) > 1:
                self._warn_once(topic, f'not recording {topic} yet: publishers disagree on '
                                f'its type ({", ".join(types)})')
                continue
            try:
                msg_type = import_message(types[0])
                self._recorder.add_channel(
                    topic, types[0], qos=[p.qos_profile for p in publishers],
                    type_hash=str(publishers[0].topic_type_hash))
            except (ImportError, AttributeError, LookupError, ValueError) as err:
                self._warn_once(topic, f'cannot record {topic} ({types[0]}): {err}')
                continue
            del self._pending[topic]
            callback, bind = self._callback(topic, msg_type)
            subscription = self.create_subscription(
                msg_type, topic, callback,
                subscription_qos([p.qos_profile for p in publishers]), raw=True)
            bind(subscription)
            self._subscribed.append((subscription, callback))
            self.get_logger().info(f'recording {topic} ({types[0]})')
        if not self._pending:
            self._timer.cancel()

    def _callback(self, topic, msg_type):
        """
        Return the subscription callback for ``topic`` and a function to bind it.

        After the message the executor hands over, the callback takes up to
        :data:`BATCH` more that are already waiting (the executor costs far more per
        message than writing it).
        """
        write = self._recorder.write
        now = time.time_ns
        handle = []

        def on_message(data):
            write(topic, data, now())
            if handle:
                with handle[0]:
                    take = handle[0].take_message
                    for _ in range(BATCH):
                        taken = take(msg_type, True)
                        if taken is None:
                            break
                        write(topic, taken[0], now())

        return on_message, lambda subscription: handle.append(subscription.handle)

    def drain(self):
        """Record the messages already received but not yet taken from the middleware."""
        for subscription, callback in self._subscribed:
            try:
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, True)
                while taken is not None:
                    callback(taken[0])
                    with subscription.handle:
                        taken = subscription.handle.take_message(subscription.msg_type, True)
            except Exception as err:  # an invalid handle after shutdown: nothing to take
                self.get_logger().debug(f'cannot drain {subscription.topic_name}: {err}')

    def close(self):
        """Record what is left (:meth:`drain`), finalize the MCAP file; idempotent."""
        recorder = getattr(self, '_recorder', None)
        if recorder is None or recorder.closed:
            return
        if self.context.ok():
            self.drain()
        recorder.close()
        counts = ', '.join(f'{t}: {n}' for t, n in recorder.counts.items()) or 'no topics'
        # After a shutdown the node's logger cannot publish to /rosout any more.
        logger = self.get_logger() if self.context.ok() else get_logger('preisach_ff.recorder')
        logger.info(f'wrote {recorder.path} ({counts})')

    def destroy_node(self):
        """Finalize the file, then destroy the node."""
        self.close()
        return super().destroy_node()


def main(args=None):
    """
    Run the recorder until SIGINT/SIGTERM; return the exit status.

    rclpy's own signal handlers would shut the context down at once, losing the messages
    still queued in the middleware; here a signal stops the spin loop instead, the queues
    are drained, the file is finalized, and only then is rclpy shut down.
    """
    if help_requested(args):
        print_help('recorder', __doc__)
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        node = RecorderNode()
    except (OSError, ValueError, ParameterException) as err:
        get_logger('recorder').error(f'cannot start: {err}')
        rclpy.try_shutdown()
        return 1
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set() and node.context.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        executor.shutdown(timeout_sec=0)
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
