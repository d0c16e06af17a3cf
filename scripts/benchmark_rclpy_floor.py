#!/usr/bin/env python3
"""
The CPU floor of an rclpy node at 1 kHz on this machine, as a share of one core.

What the compensator's budget cannot go below: a relay node that takes every
message of a 1 kHz stream and publishes it again ``N`` times (as bytes, with
nothing computed), spun exactly as the package's nodes spin
(:func:`preisach_ff.ros.runtime.spin` on an ``EventsExecutor``).  A source
process publishes 1 kHz serialized ``sensor_msgs/JointState`` references of one
channel, a sink process subscribes to every output; the relay's ``utime +
stime`` (``/proc/<pid>/stat``) is taken over ``--window`` s of the steady part.
Each ``N`` of ``--publishers`` runs ``--repeat`` times (interleaved, so that a
change of the machine's load hits every ``N`` alike); the table gives the median
and the range.  The compensator takes one stream and publishes two
(``/commands``, ``/compensator/state``): compare its share in
``scripts/benchmark_loop_cpu.py`` with the floor at ``N = 2``.

Example::

    .venv/bin/python scripts/benchmark_rclpy_floor.py --repeat 3
"""

import argparse
import os
import statistics
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from preisach_ff.app import processes  # noqa: E402

TICKS = os.sysconf('SC_CLK_TCK')
RATE_HZ = 1000.0


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--publishers', type=int, nargs='+', default=[0, 1, 2],
                   help='publishers of the relay to measure (default 0 1 2)')
    p.add_argument('--repeat', type=int, default=3, help='runs per publisher count')
    p.add_argument('--window', type=float, default=6.0, help='measured seconds')
    p.add_argument('--role', choices=('source', 'relay', 'sink'), help=argparse.SUPPRESS)
    p.add_argument('--count', type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument('--seconds', type=float, default=0.0, help=argparse.SUPPRESS)
    return p.parse_args(argv)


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


def cpu_seconds(pid):
    """Return ``utime + stime`` of ``pid`` in seconds."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def cpu_model():
    """Return the CPU's model name (``/proc/cpuinfo``)."""
    with open('/proc/cpuinfo') as f:
        return next((line.split(':', 1)[1].strip() for line in f
                     if line.startswith('model name')), 'unknown CPU')


def measure(count, window, out):
    """Return the relay's CPU share of one core with ``count`` publishers."""
    env = processes.ros_environment(processes.pick_domain_id(), os.path.join(out, 'ros_home'))
    me = [sys.executable, os.path.abspath(__file__), '--count', str(count)]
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


def main(argv=None):
    """Run the benchmark (or one of its processes); return the exit status."""
    args = parse_args(argv)
    if args.role:
        return run_role(args.role, args.count, args.seconds)
    out = tempfile.mkdtemp(prefix='rclpy_floor_')
    shares = {n: [] for n in args.publishers}
    for _ in range(args.repeat):
        for n in args.publishers:
            shares[n].append(measure(n, args.window, out))
    print(f'{os.cpu_count()} cores ({cpu_model()}); relay of a 1 kHz stream, {args.repeat} runs '
          f'of {args.window:g} s each\n')
    print('| publishers | CPU share of one core, median | range |')
    print('|---|---|---|')
    for n, values in shares.items():
        print(f'| {n} | {statistics.median(values):.3f} | '
              f'{min(values):.3f} .. {max(values):.3f} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
