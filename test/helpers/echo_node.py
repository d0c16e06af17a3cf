"""
Echo node: republish each reference's positions at once, as a latency baseline.

Subscribes ``reference`` (``sensor_msgs/JointState``) and publishes
``std_msgs/Float64MultiArray`` on ``echo`` (remap as needed), both reliable
keep-last 1000 like the compensator with ``reference_depth: 1000``, and like
it spins an ``EventsExecutor``: the same rclpy path without the compensator's
work.  Run it as ``python test/helpers/echo_node.py [--ros-args ...]``; SIGINT
ends it.
"""

import sys

from preisach_ff.ros import runtime
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


def main(args=None):
    """Spin the echo node until shut down."""
    signals = runtime.StopSignals()
    runtime.init(args, 'echo')
    node = rclpy.create_node('echo')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64MultiArray, 'echo', qos)

    def echo(msg):
        pub.publish(Float64MultiArray(data=msg.position))

    node.create_subscription(JointState, 'reference', echo, qos)
    runtime.serve(node, signals)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
