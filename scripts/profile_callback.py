#!/usr/bin/env python3
"""
CPU per message of the compensator's reference callback, in process, against the floor's.

Builds a :class:`~preisach_ff.ros.compensator_node.CompensatorNode` of
``config/demo.yaml``'s loop (one channel, mesh 400, continuous, implicit, K = 6000,
``reference_period`` 1 ms) in this process and hands its callback ``--messages``
common references (bytes, 1 ms apart) directly, no executor; then the floor relay's
work (two publishes of the same bytes, as ``scripts/benchmark_rclpy_floor.py`` with
N = 2) and the callback's parts alone.  CPU is this process's ``user + sys``
(``resource.getrusage``) over the messages, per message in microseconds: robust under
load, but without DDS delivery (the publishers have no subscriber) and without the
executor's wake-ups, which the floor relay pays alike.

Example::

    .venv/bin/python scripts/profile_callback.py --messages 20000
"""

import argparse
import os
import resource
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))   # benchmark_rclpy_floor

from benchmark_rclpy_floor import cpu_model  # noqa: E402
from preisach_ff.app import processes  # noqa: E402


def cpu_s():
    """Return this process's ``user + sys`` CPU time (s)."""
    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def per_message(work, items):
    """Return the CPU per item (us) of ``work`` over ``items``."""
    start = cpu_s()
    for item in items:
        work(item)
    return (cpu_s() - start) / len(items) * 1e6


def main(argv=None):
    """Run the profile; print a markdown table; return 0."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--messages', type=int, default=20000, help='messages per measurement')
    args = p.parse_args(argv)
    os.environ.update(processes.ros_environment(processes.pick_domain_id(),
                                                os.path.join(REPO, 'build', 'ros_home')))
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from preisach_ff.io import cdr
    from preisach_ff.ros import runtime
    from preisach_ff.ros.compensator_node import CompensatorNode
    rclpy.init(domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = CompensatorNode(parameter_overrides=[
        Parameter('channels', value=['actuator']), Parameter('mesh', value=400),
        Parameter('gain', value=6000.0), Parameter('reference_period', value=0.001)])
    codec, n = cdr.JointStateCodec(['actuator']), args.messages
    t0 = time.time_ns()
    refs = [codec.encode(t0 + k * 1_000_000, [0.5 * ((k % 400) / 200 - 1)])
            for k in range(3 * n + 2)]
    node._handle_reference(refs[0])
    node._handle_reference(refs[1])
    floor = [node.create_publisher(JointState, f'floor{k}', runtime.qos('reliable', 1000))
             for k in range(2)]
    step = node.step
    rows = [
        ('the callback (`_handle_reference`)',
         per_message(node._handle_reference, refs[2:n + 2])),
        ('floor relay: two publishes of the bytes', per_message(
            lambda data: [pub.publish(data) for pub in floor], refs[2:n + 2])),
        ('compiled step (`CompensatorStep.__call__`)', per_message(
            lambda data: step(data, time.time_ns()), refs[n + 2:2 * n + 2])),
        ('`command()` + `state()` to bytes', per_message(
            lambda data: (step.command(), step.state()), refs[:n])),
        ('`Health.record`', per_message(lambda data: node.health.record(1e-5, 2e-5),
                                        refs[:n])),
    ]
    handled = node.health.handled
    print(f'{os.cpu_count()} cores ({cpu_model()}), load average {os.getloadavg()[0]:.1f}; '
          f'{n} messages each, {handled} handled\n')
    print('| work per message | CPU (us) |\n|---|---:|')
    for name, value in rows:
        print(f'| {name} | {value:.2f} |')
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
