"""
A plain listener of the run's topics, as ``ros2 topic echo`` listens (without printing).

Subscribes ``/reference``, ``/commands``, ``/compensator/state`` and ``/output``
(reliable, keep-last 1000), deserializes every message into its Python type and
counts it; what one more subscriber costs the loop (``scripts/benchmark_loop_cpu.py
--extra N``).  SIGINT ends it.
"""

import sys

from preisach_ff.experiment.contract import TOPICS
from preisach_ff.ros import runtime
import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


def main(args=None):
    """Spin the listener until shut down."""
    signals = runtime.StopSignals()
    runtime.init(args, 'listener')
    node = rclpy.create_node('listener')
    counts = dict.fromkeys(TOPICS, 0)
    for role, topic in TOPICS.items():
        msg_type = Float64MultiArray if role == 'commands' else JointState
        node.create_subscription(msg_type, topic.recorded,
                                 lambda msg, role=role: counts.__setitem__(role, counts[role] + 1),
                                 runtime.qos('reliable', 1000))
    runtime.serve(node, signals)
    print(f'listener counted {counts}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
