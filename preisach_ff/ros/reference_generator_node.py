"""
ROS 2 node ``reference_generator``: one finite reference run on a strict time grid.

Executable ``reference_generator``.  Once the loop it drives is connected (``wait_for``,
``min_subscribers``), it publishes ``round(duration * rate) + 1`` samples of the
signal on ``reference`` (``sensor_msgs/JointState``, stamped ``t0 + k / rate``) -- or,
with ``publish_as: command``, on ``commands`` as the actuator command itself (open
loop, for identification) -- from a thread that sleeps to each sample's deadline,
and exits with status 0 when the run is complete (status 3: the loop never connected,
nothing published; 2: a bad parameter).

Start conditions, timing and exit: ``docs/nodes.md``; when the loop counts as
connected: ``docs/two_computers.md``; the signals and parameters
(listed by ``--help``): ``docs/configuration.md``.
"""

import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from . import params, runtime
from ..experiment import build, contract
from ..io import cdr
from .health import listing, matched_counts, PUBLISHERS, SUBSCRIBERS

__all__ = ['ReferenceGeneratorNode', 'main', 'link_state', 'SUBSCRIBER_TIMEOUT_S',
           'EXIT_NOT_CONNECTED', 'WAIT_LOG_S', 'BLOCK', 'DONE_POLL_S']

#: Longest wait for a matched subscriber after ``start_delay`` (s).
SUBSCRIBER_TIMEOUT_S = 30.0
#: Time the matched subscriber count must stay unchanged before the run starts (s).
STABLE_S = 0.5
#: Shortest time between two wake-ups of the publishing thread (s); higher rates publish
#: several samples per wake-up.
MIN_TIMER_PERIOD_S = 0.0005
#: Longest sleep of the publishing thread (s): how soon it sees a stop at low rates.
MAX_SLEEP_S = 0.05
#: Samples of the signal evaluated at once, ahead of their publishing.
BLOCK = 1000
#: Period of the executor thread's look whether the publishing thread is done (s).
DONE_POLL_S = 0.1
#: Longest wait for the subscribers' acknowledgements of the last samples (s).
ACK_TIMEOUT_S = 5.0
#: Period of the look for those acknowledgements (s); the executor is never blocked.
ACK_POLL_S = 0.01
#: Exit status when the ``wait_for`` topics are not connected within ``wait_timeout``.
EXIT_NOT_CONNECTED = 3
#: Seconds between two log lines of an unchanged wait for ``wait_for``.
WAIT_LOG_S = 5.0
_DEPTH = 1000


def link_state(topic, publishers, subscriptions, reports, reporters=()):
    """
    Return why ``topic`` is not connected yet (one phrase), or None when it is.

    Parameters
    ----------
    topic : str
        The resolved topic name.
    publishers, subscriptions : sequence of str
        The fully qualified node name of each publisher and subscription of
        ``topic`` on the graph.
    reports : mapping
        ``{node: {key: value}}``: every node's latest ``/diagnostics`` values
        (numbers or their text), with ``subscribers.<topic>`` and
        ``publishers.<topic>`` keys (:func:`~preisach_ff.ros.health.matched_counts`).
    reporters : set of str
        The nodes that publish ``/diagnostics``: their first report is awaited.

    Notes
    -----
    See the module docstring for the rule.

    """
    if not publishers:
        return 'no publisher on the graph'
    if not subscriptions:
        return 'no subscriber on the graph'
    counted = 0
    for prefix, nodes, peers, what in ((SUBSCRIBERS, publishers, subscriptions, 'subscriber'),
                                       (PUBLISHERS, subscriptions, publishers, 'publisher')):
        key = prefix + topic
        for node in sorted(set(nodes) | {n for n, values in reports.items() if key in values}):
            values = reports.get(node)
            if values is None:
                if node in reporters:
                    return f'no report from {node} yet'
                continue   # reports nothing: judged by its peers' counts
            if key not in values:
                continue
            count = int(float(values[key]))
            if count < len(peers):
                return f'{node} matched {count} of {len(peers)} {what}(s)'
            counted += 1
    if not counted:
        return 'no endpoint reports its matched peers (' + ', '.join(
            sorted(set(publishers) | set(subscriptions))) + ')'
    return None


def _node_names(infos):
    """Return the fully qualified node name of each graph endpoint in ``infos``."""
    return [info.node_namespace.rstrip('/') + '/' + info.node_name for info in infos]


class ReferenceGeneratorNode(Node):
    """Publish one reference run (see the module docstring); ``finished`` completes."""

    NODE_NAME = 'reference_generator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        values = self._values = params.load(self, 'reference_generator')
        self.signal = build.build_signal(values)
        self.channels = list(values['channels'])
        self.rate = values['rate']
        self.total = build.sample_count(values)
        self.published = 0
        self.finished = Future()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._created_ns = self._steady.now().nanoseconds
        self._t0_ns = self._start_ns = None
        self._waiting_logged = False
        self._counts, self._counts_since = None, self._created_ns
        self._as_command = values['publish_as'] == 'command'
        self._codec = cdr.JointStateCodec(self.channels)
        #: Further start condition (a callable, e.g. the test bench's other nodes matched).
        self.ready = None
        #: Called with every published message's bytes (a composed recorder's tap), or None.
        self.tap = None
        #: Exit status of the process: 0, or :data:`EXIT_NOT_CONNECTED`.
        self.exit_status = 0
        #: Resolved topics that must be connected before the run (``wait_for``).
        self.wait_for = [self.resolve_topic_name(t) for t in values['wait_for'] if t]
        #: Topics of ``wait_for`` connected inside this process (the test bench's taps).
        self.inside = set()
        #: ``{node: {key: value}}``: the latest ``/diagnostics`` values of every node.
        self.reports = {}
        self._report_listeners, self._reports_sub = [], None
        self._link, self._link_logged_ns, self._linked_s = None, None, 0.0
        msg_type, role = ((Float64MultiArray, 'commands') if self._as_command
                          else (JointState, 'reference'))
        self._pub = self.create_publisher(msg_type, contract.TOPICS[role].name,
                                          runtime.qos('reliable', _DEPTH))
        self._wait_timer = self.create_timer(0.02, self._wait, clock=self._steady)
        self._ack_timer = self._done_timer = self._thread = None
        self._halt = threading.Event()
        self._block, self._block_start = np.empty(0), 0
        #: What ended the publishing thread early (an exception), or None.
        self.thread_error = None
        self.get_logger().info(
            f'{values["signal"]} {values["publish_as"]} for {listing(self.channels)}: '
            f'{self.total} samples at '
            f'{self.rate:g} Hz over {values["duration"]:g} s, after {values["start_delay"]:g} s')

    def watch_reports(self, listener=None):
        """Keep every node's latest ``/diagnostics`` in :attr:`reports`; also call ``listener``."""
        if listener is not None:
            self._report_listeners.append(listener)
        if self._reports_sub is None:
            self._reports_sub = self.create_subscription(
                DiagnosticArray, contract.DIAGNOSTICS, self._on_report,
                runtime.qos('reliable', 10))

    def _on_report(self, msg):
        for status in msg.status:
            self.reports[status.hardware_id] = {kv.key: kv.value for kv in status.values}
        for listener in self._report_listeners:
            listener(msg)

    def unconnected(self):
        """Return ``(topic, why)`` of the first ``wait_for`` topic not connected, or None."""
        reports = dict(self.reports)
        reports[self.get_fully_qualified_name()] = matched_counts([self._pub])
        reporters = set(_node_names(self.get_publishers_info_by_topic(contract.DIAGNOSTICS)))
        for topic in self.wait_for:
            if topic in self.inside:
                continue
            why = link_state(topic, _node_names(self.get_publishers_info_by_topic(topic)),
                             _node_names(self.get_subscriptions_info_by_topic(topic)),
                             reports, reporters)
            if why is not None:
                return topic, why
        return None

    def _links_connected(self, now, waited):
        """Whether every ``wait_for`` topic is connected; log the wait; end it on timeout."""
        if not self.wait_for:
            return True
        self.watch_reports()
        link = self.unconnected()
        if link is None:
            if self._link is not False:
                self._link = False
                inside = [t for t in self.wait_for if t in self.inside]
                self.get_logger().info(
                    f'loop connected: {", ".join(self.wait_for)}'
                    + (f' ({", ".join(inside)} inside this process)' if inside else ''))
            return True
        self._link = None if self._link is False else self._link
        timeout = self._values['wait_timeout']
        if waited >= self._values['start_delay'] + timeout:
            self.get_logger().error(
                f'not connected after {timeout:g} s (wait_timeout): {link[0]}: {link[1]}; '
                f'the run does not start (exit status {EXIT_NOT_CONNECTED})')
            self.exit_status = EXIT_NOT_CONNECTED
            self._wait_timer.cancel()
            self.finished.set_result(0)
        elif link != self._link or now - self._link_logged_ns >= WAIT_LOG_S * 1e9:
            self._link, self._link_logged_ns = link, now
            self.get_logger().info(f'waiting for {link[0]}: {link[1]}')
        return False

    def _ready(self):
        """Whether ``min_subscribers`` and every graph subscriber are matched, for STABLE_S."""
        now = self._steady.now().nanoseconds
        counts = (self._pub.get_subscription_count(),
                  self.count_subscribers(self._pub.topic_name))
        if counts != self._counts:
            self.get_logger().info(f'reference subscribers matched/on graph: {counts}')
            self._counts, self._counts_since = counts, now
        needed = max(self._values.get('min_subscribers', 1), counts[1])
        if self.ready is not None and not self.ready():
            self._counts_since = now
        return counts[0] >= needed and now - self._counts_since >= STABLE_S * 1e9

    def _wait(self):
        waited = (self._steady.now().nanoseconds - self._created_ns) * 1e-9
        delay = self._values['start_delay']
        if waited < delay:
            return
        if not self._links_connected(self._steady.now().nanoseconds, waited):
            self._counts_since = self._steady.now().nanoseconds
            self._linked_s = waited    # the subscriber timeout counts from the connection
            return
        if not self._ready():
            if waited < max(delay, self._linked_s) + SUBSCRIBER_TIMEOUT_S:
                if not self._waiting_logged:
                    self._waiting_logged = True
                    self.get_logger().info(
                        f'waiting for {self._values.get("min_subscribers", 1)} subscriber(s) '
                        f'on {self._pub.topic_name}')
                return
            self.get_logger().warning(
                f'no matched subscriber on {self._pub.topic_name} after '
                f'{SUBSCRIBER_TIMEOUT_S:g} s; publishing anyway')
        self._wait_timer.cancel()
        self.destroy_timer(self._wait_timer)
        self._start_ns = time.monotonic_ns()    # the steady clock, as the node's STEADY_TIME
        self._t0_ns = self.get_clock().now().nanoseconds
        self.get_logger().info(
            f'publishing to {self._pub.get_subscription_count()} subscriber(s); first stamp '
            f'{self._t0_ns} ns')
        self._done_timer = self.create_timer(DONE_POLL_S, self._poll_done, clock=self._steady)
        self._thread = threading.Thread(target=self._run, name='reference', daemon=True)
        self._thread.start()

    @property
    def topic_name(self):
        """Return the topic the run is published on (``reference`` or ``commands``)."""
        return self._pub.topic_name

    def stamp_ns(self, k):
        """Stamp of sample ``k`` in nanoseconds: ``t0 + k / rate``."""
        return self._t0_ns + round(k * 1e9 / self.rate)

    def _run(self):
        """Publish the run from the thread: every sample due, then sleep to the next's."""
        period_ns = 1e9 / self.rate
        min_wait_ns = MIN_TIMER_PERIOD_S * 1e9 if period_ns < MIN_TIMER_PERIOD_S * 1e9 else 0
        try:
            while not self._halt.is_set() and self.published < self.total:
                woke_ns = time.monotonic_ns()
                self._publish_due(woke_ns)
                deadline_ns = self._start_ns + math.ceil(self.published * period_ns)
                wait_ns = max(deadline_ns, woke_ns + min_wait_ns) - time.monotonic_ns()
                if wait_ns > 0:
                    time.sleep(min(wait_ns * 1e-9, MAX_SLEEP_S))
        except Exception as err:  # noqa: B902  (rclpy shut down under it; reported)
            self.thread_error = err

    def _publish_due(self, now_ns):
        """Publish every sample due at ``now_ns`` (monotonic), stopping between two at a halt."""
        due = min(self.total, int((now_ns - self._start_ns) * self.rate // 1e9) + 1)
        encode = cdr.encode_commands if self._as_command else self._codec.encode
        publish, tap, halted = self._pub.publish, self.tap, self._halt.is_set
        while self.published < due and not halted():
            k = self.published
            data = encode(self.stamp_ns(k), self.value(k))
            publish(data)
            if tap is not None:
                tap(data)
            self.published = k + 1

    def value(self, k):
        """Return ``r(k / rate)`` of every channel, from the block of :data:`BLOCK` samples."""
        at = k - self._block_start
        if not 0 <= at < len(self._block):
            start = self._block_start = k - k % BLOCK
            t = np.arange(start, min(start + BLOCK, self.total)) / self.rate
            self._block = build.reference(self.signal, t, len(self.channels)).tolist()
            at = k - start
        return self._block[at]

    def halt(self):
        """Stop the publishing thread between two samples and wait for it (idempotent)."""
        self._halt.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()

    def _poll_done(self):
        """In the executor thread: once the publishing thread is done, finish the run."""
        if self._thread.is_alive():
            return
        self._done_timer.cancel()
        if self.thread_error is not None and self.published < self.total:
            self.get_logger().error(f'reference stopped after {self.published} of '
                                    f'{self.total} samples: {self.thread_error}')
            self.finished.set_result(self.published)
        elif self.published >= self.total and not self.finished.done():
            self._finish()

    def _finish(self):
        """Wait for the acknowledgements from a timer: the executor may serve other nodes."""
        if self._ack_timer is None:
            self._ack_since = self._steady.now().nanoseconds
            self._ack_timer = self.create_timer(ACK_POLL_S, self._finish, clock=self._steady)
        acked = self._pub.wait_for_all_acked(Duration(seconds=0))
        waited = (self._steady.now().nanoseconds - self._ack_since) * 1e-9
        if not acked and waited < ACK_TIMEOUT_S:
            return
        self._ack_timer.cancel()
        if not acked:
            self.get_logger().warning(
                f'not every subscriber acknowledged the last samples within {ACK_TIMEOUT_S:g} s')
        self.get_logger().info(f'reference complete: {self.published} samples')
        self.finished.set_result(self.published)

    def destroy_node(self):
        """Stop the publishing thread, log an interrupted run, then destroy the node."""
        self.halt()
        if not self.finished.done():
            self.get_logger().info(
                f'reference interrupted: {self.published} of {self.total} samples')
        return super().destroy_node()


def main(args=None):
    """Publish one reference run; exit 0 once complete or interrupted (2: bad parameter)."""
    return runtime.run_node(ReferenceGeneratorNode, args, until_done=True)


if __name__ == '__main__':
    raise SystemExit(main())
