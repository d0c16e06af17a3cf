#!/usr/bin/env python3
"""
Signal every supervisor the package ships mid-run; time until no process of its run is left.

Each trial starts one supervisor -- ``preisach-ff demo``, ``scripts/soak.py`` (one CPU
hog), ``scripts/repeat_demo.py`` (one run), ``scripts/split_loop.py`` (one run) -- on a
30 s reference (config/demo.yaml, its duration replaced), waits until the reference
generator logs ``publishing to`` and ``--settle`` s more (mid-run), sends the signal to
the supervisor alone and waits for it to exit.  Every process of the run carries a tag
in its environment (``PREISACH_FF_RUN_TAG``, inherited by every descendant, also once
reparented to init), so the processes left are found in ``/proc`` whatever their parent.
Reported per supervisor and signal: the supervisor's exit statuses, the longest time
from the supervisor gone to no process of the run left (s) and how many trials left one
after ``--target`` s, and whether every recording of the run opens (``open_bag``)
and is not truncated.  Exit status 0 when every trial met the target.  The trial
itself is ``test/helpers/supervisors.py``'s, which ``test/test_supervision.py`` runs too.

Example::

    .venv/bin/python scripts/benchmark_supervisors.py --trials 10
"""

import argparse
import os
import signal
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))

from helpers.supervisors import DURATION_S, SUPERVISORS, trial  # noqa: E402

SIGNALS = {'TERM': signal.SIGTERM, 'HUP': signal.SIGHUP, 'KILL': signal.SIGKILL,
           'INT': signal.SIGINT}


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--trials', type=int, default=10, help='trials per supervisor and signal')
    p.add_argument('--supervisors', nargs='+', choices=SUPERVISORS, default=list(SUPERVISORS))
    p.add_argument('--signals', nargs='+', choices=sorted(SIGNALS),
                   default=['TERM', 'HUP', 'KILL'])
    p.add_argument('--settle', type=float, default=1.0,
                   help='seconds after the run started before the signal (default 1)')
    p.add_argument('--target', type=float, default=2.0,
                   help='seconds by which no process may be left (default 2)')
    p.add_argument('--out', default=None, help='directory of the trials (default a temp dir)')
    p.add_argument('--domains', default=None, metavar='LOW-HIGH',
                   help='ROS domain ids of the trials (PREISACH_FF_DOMAIN_IDS; default all)')
    return p.parse_args(argv)


def main(argv=None):
    """Run the trials; print a table; return 0 when every trial met the target."""
    args = parse_args(argv)
    work = args.out or tempfile.mkdtemp(prefix='supervisors_')
    os.makedirs(work, exist_ok=True)
    print(f'{args.trials} trial(s) each, {DURATION_S:g} s runs signalled {args.settle:g} s '
          f'after their start; trials in {work}')
    print('| supervisor | signal | exit statuses | processes of the run | longest time to '
          f'none left (s) | trials leaving one after {args.target:g} s | recordings not '
          'readable or truncated |\n|---|---|---|---|---|---|---|', flush=True)
    failed = 0
    for name in args.supervisors:
        for sig_name in args.signals:
            results = [trial(name, SIGNALS[sig_name], work, args.settle, args.domains)
                       for _ in range(args.trials)]
            times = [r['left_s'] for r in results]
            late = sum(1 for t in times if t is None or t > args.target)
            bad = [why for r in results for why in r['files'].values() if why]
            empty = sum(1 for r in results if not r['files'])
            failed += late + len(bad)
            failed += sum(1 for r in results if not r['running'])   # ended before the signal
            statuses = sorted({r['status'] for r in results})
            running = sorted({r['running'] for r in results})
            longest = 'not gone' if None in times else f'{max(times):.2f}'
            print(f'| {name} | SIG{sig_name} | {statuses} | {running} | {longest} | {late} | '
                  f'{len(bad)}{f" ({empty} trials without one)" if empty else ""} |',
                  flush=True)
            for r in results:           # what a trial left after the wait, named
                for what in r['left']:
                    print(f'  left in {r["out"]}: {what}', file=sys.stderr, flush=True)
                for what in r.get('late', ()) if r['left_s'] is not None else ():
                    print(f'  late in {r["out"]}: {what}', file=sys.stderr, flush=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
