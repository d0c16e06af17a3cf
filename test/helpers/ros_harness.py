"""
In-process rclpy harness for the node tests: a private context, polling helpers.

The harness joins the test's ROS domain (``ros_env['ROS_DOMAIN_ID']``) with its
own ``rclpy.Context``, so tests in one pytest process never share state.
Nothing here sleeps for a fixed time to assert timing: every wait polls a
condition with a generous timeout.
"""

import os
import sys
import tempfile
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
if 'ROS_LOG_DIR' not in os.environ:
    os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='preisach_ff_test_log_')

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PYTHON = sys.executable


def reliable(depth=10000):
    """Return a reliable keep-last QoS profile."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE)


def node_argv(module, params_file, *extra):
    """Return the command line running ``preisach_ff.<module>`` with a parameters file."""
    return [PYTHON, '-m', f'preisach_ff.ros.{module}', '--ros-args',
            '--params-file', os.fspath(params_file), *extra]


class Harness:
    """A test node in its own context, with message collectors and polling."""

    def __init__(self, domain_id, name='test_harness'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.subscriptions = {}
        self.diagnostics = {}
        self.history = {}
        self.received = {}

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def spin_for(self, seconds):
        """Process callbacks for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout=30.0):
        """Process callbacks until ``predicate()`` is true; return it (False on timeout)."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return bool(predicate())
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def spin_until_quiet(self, counter, quiet=1.0, timeout=30.0):
        """Spin until ``counter()`` stops changing for ``quiet`` seconds (bounded)."""
        end = time.monotonic() + timeout
        last, since = counter(), time.monotonic()
        while time.monotonic() < end and time.monotonic() - since < quiet:
            self.executor.spin_once(timeout_sec=0.05)
            now = counter()
            if now != last:
                last, since = now, time.monotonic()
        return last

    def collect(self, msg_type, topic, depth=10000):
        """Subscribe ``topic`` (reliable); return the list that receives the messages."""
        got = self.received.setdefault(topic, [])
        self.subscriptions[topic] = self.node.create_subscription(
            msg_type, topic, got.append, reliable(depth))
        return got

    def watch_diagnostics(self):
        """
        Keep the ``/diagnostics`` values per node (``hardware_id``) as dicts.

        ``diagnostics[node]`` is the latest, ``history[node]`` every one in order.
        """
        from diagnostic_msgs.msg import DiagnosticArray

        def on_msg(msg):
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                values['_level'], values['_message'] = status.level, status.message
                self.diagnostics[status.hardware_id] = values
                self.history.setdefault(status.hardware_id, []).append(values)
        self.subscriptions['/diagnostics'] = self.node.create_subscription(
            DiagnosticArray, '/diagnostics', on_msg, reliable(100))

    def first_report(self, node, check, timeout=10.0):
        """Wait for, and return, the first report of ``node`` that satisfies ``check``."""
        def found():
            return next((d for d in self.history.get(node, []) if check(d)), None)
        self.spin_until(lambda: found() is not None, timeout)
        return found()

    def fresh_diagnostics(self, node='/compensator', timeout=10.0, check=None):
        """Wait for the next diagnostics of ``node`` (satisfying ``check``); return them."""
        self.diagnostics.pop(node, None)
        ok = self.spin_until(lambda: node in self.diagnostics and (
            check is None or check(self.diagnostics[node])), timeout)
        return self.diagnostics.get(node) if ok else None

    def node_names(self):
        """Return the fully qualified names of the nodes on the graph."""
        return {(ns.rstrip('/') + '/' + name) for name, ns in
                self.node.get_node_names_and_namespaces()}

    def wait_for_nodes(self, names, timeout=30.0):
        """Wait until every fully qualified node name in ``names`` is on the graph."""
        return self.spin_until(lambda: set(names) <= self.node_names(), timeout)

    def wait_matched(self, topics=None, timeout=30.0):
        """Wait until every collector (or those of ``topics``) has a matched publisher."""
        subs = [self.subscriptions[t] for t in (topics or self.subscriptions)]
        return self.spin_until(lambda: all(s.get_publisher_count() > 0 for s in subs), timeout)

    def call(self, srv_type, name, request=None, timeout=20.0):
        """Call service ``name`` and return the response (None on timeout)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not self.spin_until(client.service_is_ready, timeout):
                return None
            future = client.call_async(srv_type.Request() if request is None else request)
            self.spin_until(future.done, timeout)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def wait_future(self, future, timeout=20.0):
        """Spin until ``future`` is done; return its result (None on timeout)."""
        self.spin_until(future.done, timeout)
        return future.result() if future.done() else None
