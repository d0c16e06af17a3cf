"""
The closed loop's monitor: a ROS 2 node in a child process of ``preisach-ff demo``.

It runs with the loop's isolated environment (its own ``ROS_DOMAIN_ID``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), so the process that starts the
loop never joins a ROS domain nor changes its own environment.  The protocol is
one line each way:

1. Once every ``--wait NODE TOPIC COUNT`` holds -- the ``/diagnostics`` of
   ``NODE`` report at least ``COUNT`` matched subscriptions of its ``TOPIC``
   publisher -- it prints ``ready``.
2. It counts the ``output`` messages.  When it has ``--expect`` of them, or once
   its stdin is closed (the reference generator exited) and none arrived for
   ``--quiet`` seconds, it prints ``outputs <count>`` and exits with status 0.

It exits with status 1 when step 1 takes longer than ``--timeout`` seconds.
"""

import argparse
import sys
import threading
import time

__all__ = ['main']


def _parser():
    parser = argparse.ArgumentParser(
        prog='python -m preisach_ff.app.monitor', description=__doc__.split('\n\n')[0])
    parser.add_argument('--wait', nargs=3, action='append', default=[],
                        metavar=('NODE', 'TOPIC', 'COUNT'),
                        help='wait for COUNT matched subscriptions of NODE\'s TOPIC publisher')
    parser.add_argument('--expect', type=int, required=True, help='outputs of the run')
    parser.add_argument('--quiet', type=float, default=1.0,
                        help='seconds without an output that end the count after stdin '
                        'closed (default 1)')
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='longest wait for the matches (s, default 60)')
    return parser


def main(argv=None):
    """Run the monitor (see the module docstring); return the exit status."""
    args = _parser().parse_args(argv)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    from ..experiment.contract import DIAGNOSTICS, TOPICS
    from ..ros.runtime import qos

    rclpy.init()
    node = rclpy.create_node('loop_monitor')
    matched, outputs = {}, [0]

    def on_diagnostics(msg):
        for status in msg.status:
            for kv in status.values:
                if kv.key.startswith('subscribers.'):
                    matched[(status.hardware_id, kv.key[len('subscribers.'):])] = int(kv.value)

    def on_output(msg):
        outputs[0] += 1

    node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diagnostics, 10)
    node.create_subscription(JointState, TOPICS['output'].recorded, on_output,
                             qos('reliable', 1000))
    closed = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
    waits = [(name, topic, int(count)) for name, topic, count in args.wait]
    try:
        end = time.monotonic() + args.timeout
        while not all(matched.get((name, topic), 0) >= count for name, topic, count in waits):
            if time.monotonic() > end:
                missing = [f'{name} {topic}: {matched.get((name, topic), 0)} of {count}'
                           for name, topic, count in waits
                           if matched.get((name, topic), 0) < count]
                print(f'timed out waiting for matched subscriptions: {"; ".join(missing)}',
                      file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.1)
        print('ready', flush=True)
        last, since = outputs[0], time.monotonic()
        while outputs[0] < args.expect and not (
                closed.is_set() and time.monotonic() - since > args.quiet):
            rclpy.spin_once(node, timeout_sec=0.05)
            if outputs[0] != last:
                last, since = outputs[0], time.monotonic()
        print(f'outputs {outputs[0]}', flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
