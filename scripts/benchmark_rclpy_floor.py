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
``scripts/benchmark_loop_cpu.py`` with the floor at ``N = 2``.  The relay and its
measurement are ``scripts/benchmarks/floor.py``'s.

Example::

    .venv/bin/python scripts/benchmark_rclpy_floor.py --repeat 3
"""

import argparse
import os
import statistics
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks.cpu import machine  # noqa: E402
from benchmarks.floor import measure, run_role  # noqa: E402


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
    print(f'{machine()}; relay of a 1 kHz stream, {args.repeat} runs '
          f'of {args.window:g} s each\n')
    print('| publishers | CPU share of one core, median | range |')
    print('|---|---|---|')
    for n, values in shares.items():
        print(f'| {n} | {statistics.median(values):.3f} | '
              f'{min(values):.3f} .. {max(values):.3f} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
