"""The executor watch of every node process (``ros.runtime.Liveness``)."""

import os
import signal
import subprocess
import sys
import threading
import time

from preisach_ff.ros import runtime
import pytest


class _Log:
    """Keeps what the watch logs (a stand-in for an rclpy logger: same two methods)."""

    def __init__(self):
        self.lines = []

    def error(self, text):
        self.lines.append(('error', text))

    def warning(self, text):
        self.lines.append(('warning', text))


def _wait_for(predicate, timeout=30.0):
    """Poll ``predicate`` until it holds (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_a_stall_is_logged_counted_and_its_end_seen():
    watch, log = runtime.Liveness(), _Log()
    watch.start(log, threading.Event())
    beats = [time.monotonic()]
    for _ in range(4):                       # a live executor: beats, no stall
        time.sleep(0.2)
        watch.beat()
        beats.append(time.monotonic())
    # (a loaded machine may stretch this thread's own gaps between beats: a gap of
    # more than STALL_S may be a stall, of more than twice that (the watch looks
    # every STALL_S / 4) surely is one)
    gaps = [b - a for a, b in zip(beats, beats[1:])]
    late = watch.stalls
    assert sum(g > 2 * runtime.STALL_S for g in gaps) <= late <= sum(
        g > runtime.STALL_S for g in gaps) and len(log.lines) == late, (gaps, log.lines)
    # The executor thread held for twice STALL_S (the watch looks every STALL_S / 4:
    # four looks of headroom for a loaded machine), then running again.
    time.sleep(2 * runtime.STALL_S)
    watch.beat()
    assert _wait_for(lambda: log.lines and 'resumed' in log.lines[-1][1]), log.lines
    assert watch.stalls == late + 1, log.lines
    assert log.lines[-2][0] == 'error' and 'executor stalled' in log.lines[-2][1]
    assert log.lines[-1][0] == 'warning'
    assert runtime.STALL_S < watch.longest_s


STUCK = '''
import sys, threading, time
from preisach_ff.ros import runtime
runtime.STOP_GRACE_S = 1.0  # (the watch reads it at each look: the mechanism, sooner)
stop = threading.Event()
runtime.LIVENESS.finalizers.append(lambda: open(sys.argv[1], 'w').write('finalized'))
runtime.LIVENESS.start(type('L', (), {'error': print, 'warning': print})(), stop)
stop.set()                  # a stop request that the stuck executor never reaches
time.sleep(60)
print('not ended')
'''


def test_a_stop_the_stuck_executor_cannot_reach_finalizes_and_exits(tmp_path):
    marker = tmp_path / 'finalized'
    proc = subprocess.run([sys.executable, '-c', STUCK, str(marker)], capture_output=True,
                          text=True, timeout=40)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert marker.read_text() == 'finalized'
    assert 'finalizing and exiting' in proc.stdout and 'not ended' not in proc.stdout


def test_a_teardown_that_does_not_return_after_the_nodes_finalized_exits_with_their_status():
    """Every node destroyed, the middleware teardown hangs: logged, exit with the status."""
    script = '\n'.join([
        'import logging, sys, threading, time',
        'from preisach_ff.ros import runtime',
        'runtime.TEARDOWN_GRACE_S = 1.0',   # read at each look: the mechanism, sooner
        'logging.basicConfig(stream=sys.stdout, format="%(levelname)s %(message)s")',
        'stop = threading.Event()',
        'runtime.LIVENESS.start(logging.getLogger("t"), stop)',
        'stop.set()',
        'runtime.LIVENESS.finishing()',
        'runtime.LIVENESS.finalized(3)',
        'time.sleep(120)',     # a teardown that never returns
        'print("returned")',
    ])
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert 'teardown has not returned' in proc.stdout and 'returned\n' not in proc.stdout


ORPHAN = '''
import ctypes, pathlib, sys, time
from preisach_ff.ros import runtime
kind, marker = sys.argv[1], pathlib.Path(sys.argv[2])
signals = runtime.StopSignals()
runtime.LIVENESS.finalizers.append(lambda: marker.write_text('finalized'))
runtime.LIVENESS.start(type('L', (), {'error': print, 'warning': print})(), signals.stop)
marker.write_text('ready')
signals.stop.wait()          # the parent-death SIGTERM
runtime.LIVENESS.finishing()
print('finishing', flush=True)
if kind == 'sleep':
    time.sleep(120)          # a finalization that never returns
else:
    ctypes.PyDLL(None).sleep(120)   # ... holding the interpreter lock: the watch cannot run
print('not ended', flush=True)
'''

SUPERVISOR = '''
import os, sys, time
from preisach_ff.app import processes
proc = processes.start([sys.executable, '-c', sys.argv[1], *sys.argv[2:4]], dict(os.environ),
                       sys.argv[4])
print(proc.pid, flush=True)
time.sleep(120)
'''


def _gone(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[-1].split()[0] in 'ZX'
    except OSError:
        return True


@pytest.mark.parametrize('kind', ['sleep', 'interpreter_lock'])
def test_an_orphan_whose_stop_hangs_ends_by_itself(tmp_path, kind):
    """
    The supervisor killed, the child's stop hangs: it ends anyway, well before FINISH_GRACE_S.

    ``sleep``: the watch finalizes (the marker says so) and exits after ORPHAN_GRACE_S;
    ``interpreter_lock``: the watch cannot run, the kernel's SIGALRM ends it.
    """
    marker, log = tmp_path / 'marker', tmp_path / 'child.log'
    supervisor = subprocess.Popen(
        [sys.executable, '-c', SUPERVISOR, ORPHAN, kind, str(marker), str(log)],
        stdout=subprocess.PIPE, text=True)
    try:
        child = int(supervisor.stdout.readline())
        assert _wait_for(lambda: marker.exists(), 60.0), log.read_text()
        supervisor.kill()
        supervisor.wait()
        # well below FINISH_GRACE_S (60 s) and the hang (120 s): only the orphan's own
        # deadline ends it in this time
        assert _wait_for(lambda: _gone(child), 30.0), log.read_text()
    finally:
        if not _gone(child):
            os.kill(child, signal.SIGKILL)
    text = log.read_text()
    assert 'finishing' in text and 'not ended' not in text, text
    if kind == 'sleep':
        assert marker.read_text() == 'finalized', text
        assert 'supervisor died' in text, text
    else:
        assert marker.read_text() == 'ready', text
