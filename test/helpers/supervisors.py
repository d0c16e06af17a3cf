"""
One supervisor of the package signalled mid-run, and the processes of its run left after.

A trial (:func:`trial`) starts one supervisor of :data:`SUPERVISORS` on a
:data:`DURATION_S` s reference (config/demo.yaml, its duration replaced), waits until the
reference generator logs ``publishing to`` and ``settle`` s more, signals the supervisor
alone and times until no process of the run is left: every process carries
:data:`TAG` in its environment (inherited by every descendant, also once reparented to
init), found in ``/proc`` whatever its parent.  ``test_supervision`` asserts on the
trials, ``scripts/benchmark_supervisors.py`` times them.
"""

import glob
import os
import signal
import sys
import time
import uuid

from preisach_ff.app import processes
from preisach_ff.experiment import params_file
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: The environment variable that marks every process of one trial.
TAG = 'PREISACH_FF_RUN_TAG'
#: Seconds of reference of a trial's run (it is stopped long before).
DURATION_S = 30.0
#: Longest wait for a run to be under way, and for the processes to go (s).
START_TIMEOUT_S = 180.0
GONE_TIMEOUT_S = 60.0
#: The processes still there this long (s) after the supervisor are described in ``late``.
LATE_S = 2.0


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


def describe(pid):
    """Return ``'pid (state, parent ppid): command line; threads name:state@wchan ...'``."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[-1].split()
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            argv = f.read().replace(b'\0', b' ').decode(errors='replace').strip()
    except OSError:
        return f'{pid} (gone)'
    threads = []
    for task in sorted(glob.glob(f'/proc/{pid}/task/*')):
        try:
            with open(f'{task}/comm') as f, open(f'{task}/wchan') as g, \
                    open(f'{task}/stat') as h:
                threads.append(f'{f.read().strip()}:{h.read().rsplit(")", 1)[-1].split()[0]}'
                               f'@{g.read().strip() or "-"}')
        except OSError:
            pass
    return f'{pid} ({fields[0]}, parent {fields[1]}): {argv}; threads {" ".join(threads)}'


def trial(name, sig, work, settle=1.0, domains=None):
    """
    Run one trial; return a dict: ``status``, ``left_s`` (None: not gone), ``left``, ``files``.

    ``left_s``: seconds from the supervisor's exit to no process of the run left
    (polled every 10 ms); ``left``: the processes still there after :data:`GONE_TIMEOUT_S`
    (:func:`describe`), ``late``: those still there after :data:`LATE_S`.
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
        left, late = tagged(tag), []
        while left and time.monotonic() - gone_at < GONE_TIMEOUT_S:
            time.sleep(0.01)
            left = tagged(tag)
            if not late and time.monotonic() - gone_at > LATE_S:
                late = [describe(pid) for pid in left]
        left_s = None if left else time.monotonic() - gone_at
        left = [describe(pid) for pid in left]
    finally:
        for pid in tagged(tag):      # what a failed trial left behind
            os.kill(pid, signal.SIGKILL)
        processes.stop(proc)
    return {'status': status, 'left_s': left_s, 'left': left, 'late': late, 'running': running,
            'files': recordings(out), 'out': out}
