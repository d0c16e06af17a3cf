"""
The rclpy floor: a relay node that computes nothing, the CPU a node's share cannot go below.

A source process publishes a 1 kHz stream of serialized one-channel
``sensor_msgs/JointState`` references, the relay takes every message and publishes it
again ``count`` times as bytes, spun as the package's nodes spin
(:func:`preisach_ff.ros.runtime.spin` on an ``EventsExecutor``), and a sink subscribes
to every output.  Each is a process of ``scripts/benchmark_rclpy_floor.py --role``
(:func:`run_role`); :func:`measure` starts them and takes the relay's CPU share.
"""

import os
import sys
import time

from preisach_ff.app import processes

from .cpu import cpu_seconds

RATE_HZ = 1000.0
#: The script whose hidden ``--role`` runs one process of the measurement.
SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      'benchmark_rclpy_floor.py')


def run_role(role, count, seconds):
    """Run one process of the measurement: ``source``, ``relay`` or ``sink``."""
    import threading

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from preisach_ff.ros import runtime

    rclpy.init()
    node = rclpy.create_node(f'floor_{role}')
    qos = runtime.qos('reliable', 1000)
    stop = threading.Event()
    if role == 'source':
        msg = JointState(name=['actuator'], position=[0.0])
        pub = node.create_publisher(JointState, 'in', qos)
        while pub.get_subscription_count() == 0:
            time.sleep(0.05)
        time.sleep(1.0)   # the relay's outputs matched too
        start, n = time.monotonic(), 0
        while n < seconds * RATE_HZ:
            n += 1
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(n * 1_000_000, 10 ** 9)
            pause = start + n / RATE_HZ - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            pub.publish(serialize_message(msg))
    else:
        executor = EventsExecutor()
        executor.add_node(node)
        if role == 'relay':
            pubs = [node.create_publisher(JointState, f'out{k}', qos) for k in range(count)]

            def relay(data):
                for pub in pubs:
                    pub.publish(data)
            node.create_subscription(JointState, 'in', relay, qos, raw=True)
        else:
            for k in range(count):
                node.create_subscription(JointState, f'out{k}', lambda data: None, qos,
                                         raw=True)
        deadline = time.monotonic() + seconds
        runtime.spin(executor, stop, done=lambda: time.monotonic() > deadline)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def measure(count, window, out):
    """Return the relay's CPU share of one core with ``count`` publishers."""
    env = processes.ros_environment(processes.pick_domain_id(), os.path.join(out, 'ros_home'))
    me = [sys.executable, SCRIPT, '--count', str(count)]
    lasting = window + 12.0
    procs = [processes.start(me + ['--role', role, '--seconds', str(lasting)], env,
                             os.path.join(out, f'{role}{count}.log'))
             for role in ('sink', 'relay')]
    source = processes.start(me + ['--role', 'source', '--seconds', str(window + 4.0)], env,
                             os.path.join(out, f'source{count}.log'))
    try:
        time.sleep(6.0)   # start-up, matching and the source's first second
        relay = procs[1].pid
        before = cpu_seconds(relay)
        time.sleep(window)
        return (cpu_seconds(relay) - before) / window
    finally:
        for proc in [source] + procs:
            processes.stop(proc)
