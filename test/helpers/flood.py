"""
Flood one topic with stamped messages, best effort and depth 1, as fast as Python publishes.

The loss-under-load condition of ros2/rmw_implementation#278 (a depth-1
best-effort subscription flooded at over 10 kHz): ``python flood.py TOPIC KIND
COUNT`` publishes COUNT ``reference`` (``JointState`` of channel ``actuator``) or
``commands`` (``Float64MultiArray``) messages whose stamps lie on a 0.1 ms grid
from now; the first and the last :data:`SLOW` go out 2 ms apart, so that a
subscriber learning the period sees it whole, and every sample the flood loses
lies between two received stamps.  It waits for a matched subscriber first (exit 2 if none
comes within 30 s), prints ``published COUNT`` and exits 0.
"""

import sys
import time

from preisach_ff.io import cdr
from preisach_ff.ros import runtime
import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

#: Messages published slowly before the flood.
SLOW = 50
#: Stamp step of the flood (ns).
STEP_NS = 100_000


def main(argv):
    """Flood ``argv[1]`` with ``argv[3]`` messages of kind ``argv[2]``; return the status."""
    topic, kind, count = argv[1], argv[2], int(argv[3])
    rclpy.init()
    node = rclpy.create_node('flood')
    msg_type = JointState if kind == 'reference' else Float64MultiArray
    pub = node.create_publisher(msg_type, topic, runtime.qos('best_effort', 1))
    end = time.monotonic() + 30.0
    while pub.get_subscription_count() < 1:
        if time.monotonic() > end:
            return 2
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    codec = cdr.JointStateCodec(['actuator'])
    encode = codec.encode if kind == 'reference' else cdr.encode_commands
    t0 = time.time_ns()
    for k in range(count):
        pub.publish(encode(t0 + k * STEP_NS, [0.001 * (k % 500)]))
        if k < SLOW or k >= count - SLOW:
            time.sleep(0.002)
    print(f'published {count}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
