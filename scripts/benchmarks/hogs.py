"""CPU hogs: busy processes that load one core each while a benchmark runs."""

import contextlib
import math
import multiprocessing
import os
import signal
import time

from preisach_ff.app import processes


def hog(parent, deadline=math.inf):
    """Busy-loop until ``deadline`` (``time.time()``) or ``parent``'s end: load one core."""
    processes.die_with_parent(signal.SIGKILL, parent)
    x = 0
    while time.time() < deadline:
        for _ in range(100000):
            x = (x * 1103515245 + 12345) & 0xFFFFFFFF


@contextlib.contextmanager
def running(count, deadline=math.inf):
    """Keep ``count`` hogs busy (until ``deadline`` at the latest) inside the block."""
    # spawned, not forked: a hog shares no state with this process
    spawn = multiprocessing.get_context('spawn')
    hogs = [spawn.Process(target=hog, args=(os.getpid(), deadline), daemon=True)
            for _ in range(count)]
    try:
        for process in hogs:
            process.start()
        yield hogs
    finally:
        for process in hogs:
            if process.is_alive():
                process.kill()
            if process.pid is not None:
                process.join()
