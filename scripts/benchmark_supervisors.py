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
and is not truncated.  Exit status 0 when every trial met the target.

Example::

    .venv/bin/python scripts/benchmark_supervisors.py --trials 10
"""

import argparse
import glob
import os
import signal
import sys
import tempfile
import time
import uuid

import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from preisach_ff.app import processes  # noqa: E402
from preisach_ff.experiment import params_file  # noqa: E402

#: The environment variable that marks every process of one trial.
TAG = 'PREISACH_FF_RUN_TAG'
SIGNALS = {'TERM': signal.SIGTERM, 'HUP': signal.SIGHUP, 'KILL': signal.SIGKILL,
           'INT': signal.SIGINT}
#: Seconds of reference of a trial's run (it is stopped long before).
DURATION_S = 30.0
#: Longest wait for a run to be under way, and for the processes to go (s).
START_TIMEOUT_S = 180.0
GONE_TIMEOUT_S = 60.0


def supervisor_argv(name, config, out):
    """Return the command line of supervisor ``name`` on ``config`` into ``out``."""
    python = sys.executable
    return {
        'demo': [python, '-m', 'preisach_ff.app.cli', 'demo', '--config', config,
                 '--out', out],
        'soak': [python, os.path.join(REPO, 'scripts', 'soak.py'), '--duration',
                 str(DURATION_S), '--hogs', '1', '--config', config, '--out', out],
        'repeat_demo': [python, os.path.join(REPO, 'scripts', 'repeat_demo.py'), '1',
                        '--config', config, '--keep', out],
        'split_loop': [python, os.path.join(REPO, 'scripts', 'split_loop.py'), '1',
                       '--config', config, '--out', out],
    }[name]


SUPERVISORS = ('demo', 'soak', 'repeat_demo', 'split_loop')


def tagged(tag):
    """Return the pids of the running processes whose environment holds ``TAG=tag``."""
    needle = f'{TAG}={tag}'.encode() + b'\0'
    found = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f'/proc/{entry}/environ', 'rb') as f:
                if needle in f.read() + b'\0':
                    found.append(int(entry))
        except OSError:       # gone, a zombie or not ours
            pass
    return found


def long_config(directory):
    """Write config/demo.yaml with a :data:`DURATION_S` reference; return its path."""
    with open(os.path.join(REPO, 'config', 'demo.yaml')) as f:
        config = yaml.safe_load(f)
    config['reference_generator']['ros__parameters']['duration'] = DURATION_S
    path = os.path.join(directory, 'long.yaml')
    with open(path, 'w') as f:
        params_file.dump_file(config, f)
    return path


def _under_way(out):
    for path in glob.glob(os.path.join(out, '**', '*.log'), recursive=True):
        try:
            with open(path, errors='replace') as f:
                if 'publishing to' in f.read():
                    return True
        except OSError:
            pass
    return False


def recordings(out):
    """Return ``{path: None if it opens and is complete, else why}`` of the run's MCAP files."""
    from preisach_ff.io import recording
    found = {}
    for path in sorted(glob.glob(os.path.join(out, '**', '*.mcap'), recursive=True)):
        try:
            truncated = recording.open_bag(path).truncated
            found[path] = f'truncated: {truncated}' if truncated else None
        except recording.RecordingError as err:
            found[path] = str(err)
    return found


def trial(name, sig, work, settle=1.0, domains=None):
    """
    Run one trial; return a dict: ``status``, ``left_s`` (None: not gone), ``left``, ``files``.

    ``left_s``: seconds from the supervisor's exit to no process of the run left
    (polled every 10 ms); ``left``: the pids still there after :data:`GONE_TIMEOUT_S`.
    """
    tag = uuid.uuid4().hex
    out = os.path.join(work, f'{name}-{signal.Signals(sig).name}-{tag[:8]}')
    os.makedirs(out)
    env = dict(os.environ, **{TAG: tag})
    if domains:
        env['PREISACH_FF_DOMAIN_IDS'] = domains
    proc = processes.start(supervisor_argv(name, long_config(out), out), env,
                           os.path.join(out, 'supervisor.log'))
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not _under_way(out) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(settle)
        running = len(tagged(tag))
        if proc.poll() is None:
            os.kill(proc.pid, sig)          # the supervisor alone, not its group
        else:
            running = 0                     # it ended before the signal: no trial
        status = proc.wait(timeout=GONE_TIMEOUT_S)
        gone_at = time.monotonic()
        left = tagged(tag)
        while left and time.monotonic() - gone_at < GONE_TIMEOUT_S:
            time.sleep(0.01)
            left = tagged(tag)
        left_s = None if left else time.monotonic() - gone_at
    finally:
        for pid in tagged(tag):      # what a failed trial left behind
            os.kill(pid, signal.SIGKILL)
        processes.stop(proc)
    return {'status': status, 'left_s': left_s, 'left': left, 'running': running,
            'files': recordings(out), 'out': out}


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
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
