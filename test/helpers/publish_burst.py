"""
Publish a deterministic burst of messages once the recorder has subscribed, then exit.

``make_reference(i)``, ``make_command(i)`` and ``make_diagnostics(i)`` build the i-th
message of each topic, so that tests can compare what was recorded field by field.
Exit status 0 when everything was published and acknowledged, 2 if no subscriber came.
"""

import argparse
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

TOPICS = {'reference': JointState, 'commands': Float64MultiArray,
          '/diagnostics': DiagnosticArray}


def stamp_ns(i):
    """Return the header stamp of message ``i`` in nanoseconds (2 ms apart)."""
    return 1_700_000_000 * 10**9 + i * 2_000_000


def _set_stamp(header, i):
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns(i), 10**9)


def make_reference(i):
    """Return the i-th ``sensor_msgs/JointState`` on ``reference``."""
    msg = JointState(name=['joint0'], position=[0.001 * i], velocity=[-0.5 * i],
                     effort=[])
    _set_stamp(msg.header, i)
    msg.header.frame_id = f'ref{i}'
    return msg


def make_command(i):
    """Return the i-th ``std_msgs/Float64MultiArray`` on ``commands``."""
    msg = Float64MultiArray(data=[float(i), 2.5 * i, -1.0e-3 * i])
    msg.layout.dim = [MultiArrayDimension(label='u', size=3, stride=3)]
    msg.layout.data_offset = i % 7
    return msg


def make_diagnostics(i):
    """Return the i-th ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``."""
    msg = DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.WARN, name='burst', message=f'message {i}',
        hardware_id='hw', values=[KeyValue(key='i', value=str(i))])])
    _set_stamp(msg.header, i)
    return msg


def _wait_for_subscribers(publishers, timeout):
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() < 1 for p in publishers):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def main(argv=None):
    """Publish ``--count`` messages per topic at ``--rate`` Hz; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--count', type=int, default=200, help='messages per topic')
    parser.add_argument('--diagnostics', type=int, default=5,
                        help='DiagnosticArray messages (one every count/N)')
    parser.add_argument('--rate', type=float, default=500.0, help='messages/s per topic')
    parser.add_argument('--skip', type=int, nargs='*', default=[],
                        help='indices of references not to publish (lost samples)')
    parser.add_argument('--timeout', type=float, default=30.0,
                        help='seconds to wait for the subscribers and the acks')
    args = parser.parse_args(argv)

    rclpy.init()
    node = rclpy.create_node('publish_burst')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(args.count, 10),
                     reliability=ReliabilityPolicy.RELIABLE)
    reference = node.create_publisher(JointState, 'reference', qos)
    commands = node.create_publisher(Float64MultiArray, 'commands', qos)
    diagnostics = node.create_publisher(DiagnosticArray, '/diagnostics', qos)
    publishers = [reference, commands] + ([diagnostics] if args.diagnostics else [])
    try:
        if not _wait_for_subscribers(publishers, args.timeout):
            print('publish_burst: no subscriber on every topic', file=sys.stderr)
            return 2
        every = max(1, args.count // max(args.diagnostics, 1))
        period = 1.0 / args.rate
        start = time.monotonic()
        skip = set(args.skip)
        for i in range(args.count):
            if i not in skip:
                reference.publish(make_reference(i))
            commands.publish(make_command(i))
            if args.diagnostics and i % every == 0 and i // every < args.diagnostics:
                diagnostics.publish(make_diagnostics(i // every))
            delay = start + (i + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        acked = all(p.wait_for_all_acked(Duration(seconds=args.timeout)) for p in publishers)
        print(f'publish_burst: published {args.count} per topic, acked={acked}', flush=True)
        return 0 if acked else 3
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
