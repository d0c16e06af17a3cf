"""
No orphaned node: every supervisor the package ships, signalled mid-run, leaves no process.

Each case starts a supervisor (``preisach-ff demo``, ``scripts/soak.py``,
``scripts/repeat_demo.py``, ``scripts/split_loop.py``) on a 30 s run, sends it SIGTERM,
SIGHUP or SIGKILL once the reference is under way, and then counts the processes of the
run still alive (found by a tag in their environment, whatever their parent is now):
none may be left, whoever stops them (the supervisor itself, or the parent-death signal
after a SIGKILL), and every recording of the run must open complete (not truncated).
The time they take is measured by ``scripts/benchmark_supervisors.py``, not here.
"""

import os
import signal
import subprocess
import sys
import time

import pytest

from helpers import supervisors

#: The supervisor's exit status per signal: ``128 + signal`` once it stopped its
#: children, the signal itself for SIGKILL (it cannot react).
STATUS = {signal.SIGTERM: 128 + signal.SIGTERM, signal.SIGHUP: 128 + signal.SIGHUP,
          signal.SIGKILL: -signal.SIGKILL}


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('sig', list(STATUS), ids=lambda s: signal.Signals(s).name)
@pytest.mark.parametrize('supervisor', supervisors.SUPERVISORS)
def test_a_signalled_supervisor_leaves_no_process_and_a_readable_recording(
        supervisor, sig, tmp_path):
    result = supervisors.trial(supervisor, sig, str(tmp_path), domains=None)
    log = f'{result["out"]}/supervisor.log'
    assert result['running'] >= 3, (result, open(log).read()[-2000:])   # it was mid-run
    assert result['status'] == STATUS[sig], open(log).read()[-2000:]
    assert not result['left'], f'processes left: {result["left"]}'
    assert result['left_s'] is not None
    assert result['files'], 'no recording'
    assert all(why is None for why in result['files'].values()), result['files']


def test_stopped_is_the_status_a_shell_reports():
    from preisach_ff.app import processes
    stop = processes.Stopped(signal.SIGTERM)
    assert (stop.status, stop.name) == (143, 'SIGTERM')
    assert isinstance(stop, BaseException) and not isinstance(stop, Exception)


# A supervisor in miniature: one child (a sleeper reporting its pid), stopped in a
# ``finally`` under processes.supervising() -- as the package's supervisors do.
MINI = '''
import os, signal, sys
from preisach_ff.app import processes
# as a supervisor started in the background by a non-interactive shell (``cmd &``):
# SIGINT ignored, which its children would inherit across exec
signal.signal(signal.SIGINT, signal.SIG_IGN)
child = processes.start([sys.executable, '-c', 'import time; print("up", flush=True); '
                         'time.sleep(120)'], dict(os.environ))
try:
    with processes.supervising():
        try:
            print(child.pid, flush=True)     # the handlers are in place: the test may signal
            child.wait()
        finally:
            print('child', processes.stop(child), flush=True)
except processes.Stopped as stop:
    sys.exit(stop.status)
'''


def _alive(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return False


def _gone(pid, timeout=30.0):
    deadline = time.monotonic() + timeout
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    return not _alive(pid)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGKILL],
                         ids=lambda s: signal.Signals(s).name)
def test_a_child_stops_with_its_supervisor(sig):
    mini = subprocess.Popen([sys.executable, '-c', MINI], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    # the child's "up" (its interpreter started: a SIGINT before that is a fatal error in
    # its start-up, status 1) and the supervisor's line with its pid, in either order
    lines = {mini.stdout.readline().strip() for _ in range(2)}
    assert 'up' in lines, lines
    child = int(*(lines - {'up'}))
    assert _alive(child)
    os.kill(mini.pid, sig)
    out, _ = mini.communicate(timeout=60)
    assert _gone(child), 'the child outlived its supervisor'
    if sig == signal.SIGKILL:       # the parent-death signal: SIGTERM to the child
        assert mini.returncode == -signal.SIGKILL and out == ''
    else:                           # stopped by the supervisor: SIGINT, then gone
        assert mini.returncode == 128 + sig
        assert out.split() == ['child', str(-signal.SIGINT)]
