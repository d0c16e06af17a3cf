"""The executor watch of every node process (``ros.runtime.Liveness``)."""

import subprocess
import sys
import threading
import time

from preisach_ff.ros import runtime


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
