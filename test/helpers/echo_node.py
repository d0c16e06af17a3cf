"""
Echo node: republish each reference's positions at once, as a latency baseline.

Subscribes ``reference`` (``sensor_msgs/JointState``) and publishes
``std_msgs/Float64MultiArray`` on ``echo`` (remap as needed), both reliable
keep-last 1000 like the compensator with ``reference_depth: 1000``, and like
it takes up to :data:`BATCH` waiting messages per callback: the same rclpy
path without the compensator's work.  Run it as
``python test/helpers/echo_node.py [--ros-args ...]``; SIGINT ends it.
"""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

#: Waiting messages taken per callback (as ``preisach_ff.ros.runtime.BATCH``).
BATCH = 100


def main(args=None):
    """Spin the echo node until shut down."""
    rclpy.init(args=args)
    node = rclpy.create_node('echo')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64MultiArray, 'echo', qos)

    def echo(msg):
        pub.publish(Float64MultiArray(data=msg.position))

    def on_reference(msg):
        echo(msg)
        with sub.handle:  # like the compensator: take what waits without the executor
            for _ in range(BATCH):
                taken = sub.handle.take_message(JointState, False)
                if taken is None:
                    break
                echo(taken[0])

    sub = node.create_subscription(JointState, 'reference', on_reference, qos)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
