#!/usr/bin/env python3
"""
Run ``preisach-ff demo`` N times in a row; print how many lost no sample, and the worst miss.

Each run gets a fresh output directory and its own ROS domain.  ``--hog`` keeps
one CPU hog per core busy at normal priority during every run (what ``yes >
/dev/null`` does); ``--cold`` clears the compiled kernels' cache before the first
run, as on a fresh clone; ``--config`` runs another parameters file (e.g.
``config/paper_uniform_chirp.yaml``).  A run passes when the demo exits with
status 0 (every one of its samples recorded and paired).  Exit status 0 when
every run passed; stopped by SIGINT, SIGTERM or SIGHUP it stops the running demo (which
stops its processes) and the hogs and exits with ``128 + signal``; killed, the demo and
the hogs stop by themselves (:mod:`preisach_ff.app.processes`).

Example::

    .venv/bin/python scripts/repeat_demo.py 20 --cold
    .venv/bin/python scripts/repeat_demo.py 10 --hog
"""

import argparse
import glob
import os
import re
import sys
import tempfile
import time

from tqdm import tqdm

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks import hogs  # noqa: E402
from preisach_ff.app import processes  # noqa: E402

#: Seconds a demo may take to stop its own processes once asked (its stop waits for each).
DEMO_STOP_S = 30.0

_MISSING = re.compile(r'(\d+) of (\d+) samples missing')


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('runs', type=int, help='number of demo runs')
    p.add_argument('--hog', action='store_true', help='one CPU hog per core during the runs')
    p.add_argument('--cold', action='store_true',
                   help='clear the kernel cache before the first run')
    p.add_argument('--config', default=None, help='parameters file (default config/demo.yaml)')
    p.add_argument('--keep', default=None, help='directory for the runs (default a temp dir)')
    return p.parse_args(argv)


def clear_kernel_cache():
    """Remove the compiled kernels (numba's ``.nbi``/``.nbc`` files); return how many."""
    from preisach_ff.core import kernels
    where = kernels.CACHE_DIR or os.path.join(os.path.dirname(kernels.__file__), '__pycache__')
    files = glob.glob(os.path.join(where, '**', 'kernels.*.nb[ic]'), recursive=True)
    for path in files:
        os.remove(path)
    return len(files)


def run_once(out, config):
    """Run one demo into ``out``; return ``(exit status, samples missing, last line)``."""
    argv = [sys.executable, '-m', 'preisach_ff.app.cli', 'demo', '--out', out]
    if config:
        argv += ['--config', config]
    os.makedirs(out, exist_ok=True)
    log = os.path.join(out, 'demo.log')
    proc = processes.start(argv, dict(os.environ), log)
    try:
        proc.wait()
    finally:
        status = processes.stop(proc, timeout=DEMO_STOP_S)
    with open(log, errors='replace') as f:
        text = f.read()
    found = _MISSING.findall(text)
    missing = int(found[-1][0]) if found else (0 if status == 0 else None)
    lines = text.strip().splitlines()
    return status, missing, lines[-1] if lines else ''


def main(argv=None):
    """Run the demos; return 0 when every run passed."""
    args = parse_args(argv)
    base = args.keep or tempfile.mkdtemp(prefix='repeat_demo_')
    if args.cold:
        print(f'cleared {clear_kernel_cache()} compiled kernel files')
    results = []
    started = time.monotonic()
    try:
        with hogs.running(os.cpu_count() if args.hog else 0), processes.supervising():
            for k in tqdm(range(args.runs), desc='demo runs', unit='run'):
                status, missing, last = run_once(os.path.join(base, f'run{k:03d}'),
                                                 args.config)
                results.append((status, missing))
                if status != 0:
                    tqdm.write(f'run {k}: exit status {status}: {last}')
    except processes.Stopped as stop:
        print(f'repeat_demo: {stop} after {len(results)} of {args.runs} runs; runs in {base}',
              file=sys.stderr)
        return stop.status
    passed = sum(1 for status, _ in results if status == 0)
    misses = [m for _, m in results if m is not None]
    failed_otherwise = sum(1 for status, m in results if status != 0 and m in (None, 0))
    print(f'{passed} of {args.runs} runs passed (0 samples missing); worst miss '
          f'{max(misses, default=0)} samples; {failed_otherwise} failed for another reason; '
          f'{"with" if args.hog else "without"} a CPU hog per core; '
          f'{time.monotonic() - started:.0f} s; runs in {base}')
    return 0 if passed == args.runs else 1


if __name__ == '__main__':
    sys.exit(main())
