"""
CPU hogs: busy processes that load one core each while a benchmark runs.

Each hog is a plain interpreter started by :func:`preisach_ff.app.processes.start`
(its own process group, the parent-death signal), not a ``multiprocessing``
process: a spawned one brings ``multiprocessing``'s resource tracker along, a
process of the run that no parent-death signal ends (it waits for the end of its
pipe).
"""

import contextlib
import math
import os
import sys

from preisach_ff.app import processes

#: The hog's program: busy until the deadline (``time.time()``, argv[1]).
_HOG = '''
import sys, time
deadline, x = float(sys.argv[1]), 0
while time.time() < deadline:
    for _ in range(100000):
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF
'''


@contextlib.contextmanager
def running(count, deadline=math.inf):
    """Keep ``count`` hogs busy (until ``deadline`` at the latest) inside the block."""
    hogs = []
    try:
        for _ in range(count):
            hogs.append(processes.start([sys.executable, '-c', _HOG, repr(float(deadline))],
                                        dict(os.environ)))
        yield hogs
    finally:
        for hog in hogs:
            if hog.poll() is None:
                hog.kill()
            hog.wait()
