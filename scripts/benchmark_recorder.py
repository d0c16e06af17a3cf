#!/usr/bin/env python3
"""
Benchmark the MCAP recorder: sustained messages/s with nothing lost.

For each rate, a recorder process (``python -m preisach_ff.ros.recorder_node``) and one
publisher process (this script with ``--publisher``) run in a private, localhost-only
ROS domain.  The publisher waits until the recorder has subscribed to all of its K
``sensor_msgs/JointState`` topics, publishes one message per topic every 1/R s for D
seconds, and waits for the acknowledgements; then the recorder is stopped with SIGINT
and the messages in the file are counted.  Prints a markdown table.

Example::

    .venv/bin/python scripts/benchmark_recorder.py --topics 5 --rates 1000 3000 6000
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from preisach_ff.app import processes  # noqa: E402


def _topics(count):
    return [f'bench/joint{k}' for k in range(count)]


def publish(args):
    """Publish K topics at ``args.rate`` for ``args.duration`` s; print a JSON summary."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('benchmark_publisher')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                     reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(JointState, t, qos) for t in _topics(args.topics)]
    deadline = time.monotonic() + args.timeout
    while any(p.get_subscription_count() < 1 for p in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'recorder did not subscribe'}))
            return 2
        time.sleep(0.05)
    msg = JointState(name=['joint0'], position=[0.0], velocity=[0.0], effort=[0.0])
    period = 1.0 / args.rate
    ticks = int(round(args.rate * args.duration))
    clock = node.get_clock()
    start = time.monotonic()
    for tick in range(ticks):
        msg.header.stamp = clock.now().to_msg()
        msg.position[0] = float(tick)
        for pub in pubs:
            pub.publish(msg)
        delay = start + (tick + 1) * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    elapsed = time.monotonic() - start
    acked = all(p.wait_for_all_acked(Duration(seconds=args.timeout)) for p in pubs)
    print(json.dumps({'published': ticks * len(pubs), 'elapsed': elapsed, 'acked': acked}))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _read_statistics(path):
    """Return (message count, seconds from first to last log time) of an MCAP file."""
    from mcap.reader import make_reader
    with open(path, 'rb') as stream:
        stats = make_reader(stream, validate_crcs=True).get_summary().statistics
    return stats.message_count, (stats.message_end_time - stats.message_start_time) * 1e-9


def run_one(args, rate, workdir):
    """Run one recorder + publisher pair at ``rate``; return a result dict."""
    env = processes.ros_environment(processes.pick_domain_id(), os.path.join(workdir, 'ros'))
    output = os.path.join(workdir, f'bench-{int(rate)}.mcap')
    topics = '[' + ', '.join(f"'{t}'" for t in _topics(args.topics)) + ']'
    recorder = processes.start(
        [sys.executable, '-m', 'preisach_ff.ros.recorder_node', '--ros-args',
         '-p', f'topics:={topics}', '-p', f'output:={output}',
         '-p', f'compression:={args.compression}'],
        env, os.path.join(workdir, f'recorder-{int(rate)}.log'))
    try:
        result = subprocess.run(
            [sys.executable, os.path.abspath(__file__), '--publisher',
             '--topics', str(args.topics), '--rate', str(rate),
             '--duration', str(args.duration), '--depth', str(args.depth),
             '--timeout', str(args.timeout)],
            env=env, capture_output=True, text=True, timeout=args.duration + 3 * args.timeout)
    finally:
        status = processes.stop(recorder, timeout=args.timeout)
    lines = [line for line in result.stdout.splitlines() if line.startswith('{')]
    if result.returncode != 0 or not lines or status != 0:
        raise RuntimeError(f'rate {rate}: publisher rc={result.returncode} recorder '
                           f'rc={status}\n{result.stdout}{result.stderr}')
    report = json.loads(lines[-1])
    recorded, span = _read_statistics(output)
    return {'rate': rate, 'offered': rate * args.topics, 'published': report['published'],
            'publish_rate': report['published'] / report['elapsed'],
            'recorded': recorded, 'lost': report['published'] - recorded,
            'achieved': recorded / max(span, 1e-9)}


def main(argv=None):
    """Parse arguments; run the publisher (``--publisher``) or the whole benchmark."""
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0] + ' Prints a markdown table.')
    parser.add_argument('--topics', type=int, default=5, help='topics K (default 5)')
    parser.add_argument('--rates', type=float, nargs='+', default=[1000.0, 3000.0, 6000.0],
                        help='publish rates per topic in Hz (default 1000 3000 6000)')
    parser.add_argument('--duration', type=float, default=5.0,
                        help='seconds of publishing per rate (default 5)')
    parser.add_argument('--depth', type=int, default=10,
                        help='publisher history depth, keep last (default 10)')
    parser.add_argument('--compression', default='zstd', choices=['zstd', 'lz4', 'none'])
    parser.add_argument('--timeout', type=float, default=20.0,
                        help='seconds to wait for discovery, acks and shutdown')
    parser.add_argument('--publisher', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--rate', type=float, default=1000.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publisher:
        return publish(args)

    rows = []
    with tempfile.TemporaryDirectory(prefix='benchmark_recorder-') as workdir:
        for rate in args.rates:
            row = run_one(args, rate, workdir)
            rows.append(row)
            print(f'rate {rate:g} Hz x {args.topics}: {row}', file=sys.stderr, flush=True)
    print(f'{args.topics} JointState topics, {args.duration:g} s each, publisher depth '
          f'{args.depth}, compression {args.compression}\n')
    print('| offered rate (msgs/s) | published (msgs/s achieved) | recorded | lost '
          '| recorded msgs/s (first to last log time) |')
    print('|---:|---:|---:|---:|---:|')
    for row in rows:
        print(f"| {row['offered']:.0f} ({args.topics} x {row['rate']:g} Hz) "
              f"| {row['published']} ({row['publish_rate']:.0f}) | {row['recorded']} "
              f"| {row['lost']} | {row['achieved']:.0f} |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
