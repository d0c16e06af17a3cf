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


def test_a_stall_is_logged_counted_and_its_end_seen():
    watch, log = runtime.Liveness(), _Log()
    watch.start(log, threading.Event())
    for _ in range(4):                       # a live executor: beats, no stall
        time.sleep(0.2)
        watch.beat()
    assert watch.stalls == 0 and log.lines == []
    time.sleep(runtime.STALL_S + 0.6)        # the executor thread is held
    assert watch.stalls == 1 and log.lines[0][0] == 'error'
    assert 'executor stalled' in log.lines[0][1]
    watch.beat()
    time.sleep(0.5)
    assert watch.stalls == 1 and watch.longest_s > runtime.STALL_S
    assert log.lines[-1][0] == 'warning' and 'resumed' in log.lines[-1][1]


STUCK = '''
import sys, threading, time
from preisach_ff.ros import runtime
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
