#!/usr/bin/env python3
"""
CPU of every process of the demo loop at 1 kHz, as a share of one core.

Runs ``preisach-ff demo`` (of this checkout, or of another with ``--python``)
on a copy of ``--config`` lasting ``--duration`` s, and samples ``utime +
stime`` of the demo process and of every process below it from
``/proc/<pid>/stat`` every 50 ms.  The steady part is taken from the recording
itself: from ``--settle`` s after the first recorded ``/reference`` message to
the last one (receive times).  Reported per process and in total: the CPU share
of one core over the steady part, per 1 kHz channel, and the start-up CPU (from
the start of each process to the first reference).  With ``--extra N``, N
plain subscribers of ``/reference``, ``/commands``, ``/compensator/state`` and
``/output`` (what ``ros2 topic echo`` does) run beside the loop, to show what a
listener costs.  Prints a markdown table with ``nproc`` and the CPU model.

With ``--floor``: in one run, alternating, ``--repeat`` times (default 5) the floor
relay of ``scripts/benchmark_rclpy_floor.py`` with ``N = 2`` and ``N = 1``
publishers and the demo loop (and, with ``--against PYTHON``, the demo of another
checkout's interpreter right after it: old and new code in the same rounds); each
process's steady CPU is printed beside the floor it is held against, as a ratio: the
compensator (takes one stream, publishes two) against ``N = 2``; the test bench
against the sum of its nodes' floors, ``2 x N=1`` (the plant takes one stream and
publishes one: ``N = 1``; the generator publishes one stream, the recorder takes
one, ``/compensator/state``, the rest it is handed in the process: together one
relay ``N = 1`` again); the whole loop against
``N=2 + 2 x N=1``.  Each ratio is taken per round (floor and loop measured a minute
apart at most) and the median and range of the rounds is printed.  Against the noise
(the floor relay itself moves by a fifth between rounds on a shared machine): five
rounds by default, the median of their ratios (not the ratio of medians), and each
floor window as long as the loop's steady part (``--duration`` - ``--settle``) unless
``--window`` says otherwise.

Example::

    .venv/bin/python scripts/benchmark_loop_cpu.py --duration 10
    .venv/bin/python scripts/benchmark_loop_cpu.py --duration 10 --floor
    .venv/bin/python scripts/benchmark_loop_cpu.py --duration 10 --floor \
        --against ../other-checkout/.venv/bin/python
"""

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile

import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks import floor  # noqa: E402
from benchmarks.cpu import (load_average, machine, reference_window, Sampler,  # noqa: E402
                            steady_rows)
from preisach_ff.app import processes  # noqa: E402
LISTENER = os.path.join(REPO, 'test', 'helpers', 'listener.py')


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--config', default=os.path.join(REPO, 'config', 'demo.yaml'),
                   help='parameters file (default config/demo.yaml)')
    p.add_argument('--duration', type=float, default=10.0, help='reference length (s)')
    p.add_argument('--settle', type=float, default=1.0,
                   help='seconds after the first reference before the steady part')
    p.add_argument('--python', default=sys.executable,
                   help='interpreter whose preisach_ff runs the demo (default this one)')
    p.add_argument('--extra', type=int, default=0, help='extra plain subscriber processes')
    p.add_argument('--out', default=None, help='demo output directory (default a temp dir)')
    p.add_argument('--floor', action='store_true',
                   help='alternate with the rclpy floor relay (N = 2, N = 1); print ratios')
    p.add_argument('--repeat', type=int, default=5, help='rounds of --floor (default 5)')
    p.add_argument('--window', type=float, default=None,
                   help='measured seconds of each floor relay run (default the loop\'s '
                   'steady part, --duration - --settle)')
    p.add_argument('--against', default=None, metavar='PYTHON',
                   help='with --floor: also the demo of this interpreter in every round')
    return p.parse_args(argv)


def run_loop(args, out):
    """Run the demo once; return ``(rows, header, last line, exit status, channels)``, or None."""
    with open(args.config) as f:
        config = yaml.safe_load(f)
    config.setdefault('reference_generator', {}).setdefault('ros__parameters', {})
    config['reference_generator']['ros__parameters']['duration'] = float(args.duration)
    channels = config.get('/**', {}).get('ros__parameters', {}).get('channels', ['actuator'])
    config_path = os.path.join(out, 'loop.yaml')
    os.makedirs(out, exist_ok=True)
    with open(config_path, 'w') as f:
        yaml.safe_dump(config, f)
    domain = processes.pick_domain_id()
    env = processes.ros_environment(domain, os.path.join(out, 'ros_home'))
    extra = [processes.start([sys.executable, LISTENER], env, os.path.join(out, f'l{k}.log'))
             for k in range(args.extra)]
    demo = subprocess.Popen([args.python, '-m', 'preisach_ff.app.cli', 'demo', '--config',
                             config_path, '--out', out, '--domain-id', str(domain)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=out)   # not this checkout: --python's preisach_ff runs
    sampler = Sampler([demo.pid] + [p.pid for p in extra])
    sampler.start()
    output = demo.communicate()[0]
    sampler.stop.set()
    sampler.join()
    for proc in extra:
        processes.stop(proc)
    try:
        first, last, count = reference_window(os.path.join(out, 'demo.mcap'))
    except Exception as err:  # noqa: B902  (no file, a damaged one, no reference)
        print(output + f'\nno recording to measure: {err}', file=sys.stderr)
        return None
    rows = steady_rows(sampler, first + args.settle, last, first)
    header = (f'{machine()}; {count} references in {last - first:.2f} s, steady part '
              f'{last - first - args.settle:.2f} s; {len(channels)} channel(s); '
              f'demo exit status {demo.returncode}')
    missing = [line for line in output.splitlines() if 'missing' in line]
    return rows, header, missing[-1] if missing else output.strip().splitlines()[-1], \
        demo.returncode, len(channels)


def floor_rounds(args, out):
    """Run ``--repeat`` rounds of floor N=2, N=1 and the loop(s); print the ratios."""
    window = args.window if args.window is not None else max(args.duration - args.settle, 1.0)
    pythons = [args.python] + ([args.against] if args.against else [])
    rounds = {python: [] for python in pythons}
    for k in range(args.repeat):
        load = load_average()
        n2 = floor.measure(2, window, out)
        n1 = floor.measure(1, window, out)
        for which, python in enumerate(pythons):
            result = run_loop(argparse.Namespace(**dict(vars(args), python=python)),
                              os.path.join(out, f'loop{k}_{which}'))
            if result is None:
                return 1
            rows, header, last, status, _ = result
            shares = {name: share for name, share, _ in rows}
            rounds[python].append(dict(n2=n2, n1=n1, load=load, status=status, last=last,
                                       compensator=shares.get('compensator', math.nan),
                                       bench=shares.get('test_bench', math.nan),
                                       total=sum(shares.values())))
            print(f'round {k + 1}{"" if len(pythons) == 1 else f" ({python})"}: load {load}; '
                  f'floor N=2 {n2:.3f}, N=1 {n1:.3f}; '
                  + ', '.join(f'{name} {share:.3f}' for name, share in shares.items())
                  + f'; {last}', flush=True)
    print(f'\n{header}; {args.repeat} rounds, floor windows of {window:g} s, load average at '
          'the rounds\' starts ' + ', '.join(r['load'] for r in rounds[args.python]))
    for python in pythons:
        print(('' if len(pythons) == 1 else f'\n{python}:') + '\n')
        ratio_table(rounds[python])
    return max(r['status'] for runs in rounds.values() for r in runs)


def ratio_table(rounds):
    """Print the markdown table of each process's CPU and its ratio to its floor."""
    print('| process | floor held against | steady CPU (median, range) | floor (median) '
          '| ratio to the floor (median, range) |\n|---|---|---|---|---|')
    for key, against, floor_of in (
            ('compensator', 'N=2', lambda r: r['n2']),
            ('bench', '2 x N=1', lambda r: 2 * r['n1']),
            ('total', 'N=2 + 2 x N=1', lambda r: r['n2'] + 2 * r['n1'])):
        values = [r[key] for r in rounds]
        floors = [floor_of(r) for r in rounds]
        ratios = [v / f for v, f in zip(values, floors)]
        name = {'bench': 'test_bench', 'total': '**whole loop**'}.get(key, key)
        print(f'| {name} | {against} | {statistics.median(values):.3f} '
              f'({min(values):.3f} .. {max(values):.3f}) | {statistics.median(floors):.3f} | '
              f'**{statistics.median(ratios):.2f}** ({min(ratios):.2f} .. {max(ratios):.2f}) |')


def main(argv=None):
    """Run the benchmark; return the exit status."""
    args = parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix='loop_cpu_')
    if args.floor:
        return floor_rounds(args, out)
    result = run_loop(args, out)
    if result is None:
        return 1
    rows, header, last, status, channels = result
    print(header)
    print('\n| process | steady CPU (share of one core) | start-up CPU (s) |\n|---|---|---|')
    for name, share, startup in rows:
        print(f'| {name} | {share:.3f} | {startup:.2f} |')
    total = sum(row[1] for row in rows)
    print(f'| **total** | **{total:.3f}** ({total / channels:.3f} per channel) | '
          f'**{sum(row[2] for row in rows):.2f}** |')
    print('\n' + last)
    return status


if __name__ == '__main__':
    sys.exit(main())
