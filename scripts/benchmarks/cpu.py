"""CPU time of processes and their trees from ``/proc``, over a run's steady part."""

import os
import threading
import time

TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid):
    """Return ``utime + stime`` of ``pid`` in seconds, or None once it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS


def children(pid):
    """Return the pids of every process below ``pid``."""
    parents = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open(f'/proc/{entry}/stat') as f:
                    parents[int(entry)] = int(f.read().rsplit(')', 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    found, frontier = [], [pid]
    while frontier:
        parent = frontier.pop()
        kids = [p for p, pp in parents.items() if pp == parent]
        found += kids
        frontier += kids
    return found


def process_name(pid):
    """Return a short name of a process from its command line."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            argv = f.read().decode(errors='replace').split('\0')
    except OSError:
        return str(pid)
    if '-m' in argv:
        return argv[argv.index('-m') + 1].rsplit('.', 1)[-1].removesuffix('_node')
    return os.path.basename(argv[1] if len(argv) > 1 and argv[1] else argv[0])


def cpu_model():
    """Return the CPU's model name (``/proc/cpuinfo``)."""
    try:
        with open('/proc/cpuinfo') as f:
            return next((line.split(':', 1)[1].strip() for line in f
                         if line.startswith('model name')), 'unknown CPU')
    except OSError:
        return 'unknown CPU'


def machine():
    """Return ``'<n> cores (<CPU model>)'`` of this machine."""
    return f'{os.cpu_count()} cores ({cpu_model()})'


def load_average():
    """Return the 1-minute load average as text."""
    return f'{os.getloadavg()[0]:.2f}'


class Sampler(threading.Thread):
    """Sample the CPU seconds of a process tree every 50 ms: ``{pid: [(time, s), ...]}``."""

    def __init__(self, roots):
        super().__init__(daemon=True)
        self.roots, self.samples, self.names = list(roots), {}, {}
        self.stop = threading.Event()

    def run(self):
        """Sample until :attr:`stop` is set."""
        while not self.stop.is_set():
            now = time.time()
            for pid in self.roots + [c for r in self.roots for c in children(r)]:
                seconds = cpu_seconds(pid)
                if seconds is None:
                    continue
                # named again while it runs: a child is seen first between fork and exec
                self.names[pid] = process_name(pid) or self.names.get(pid, str(pid))
                self.samples.setdefault(pid, []).append((now, seconds))
            time.sleep(0.05)

    def at(self, pid, when):
        """Return the CPU seconds of ``pid`` at time ``when`` (linear between samples)."""
        points = self.samples[pid]
        before = [p for p in points if p[0] <= when]
        after = [p for p in points if p[0] >= when]
        if not before:
            return 0.0
        if not after:
            return before[-1][1]
        (t0, c0), (t1, c1) = before[-1], after[0]
        return c0 if t1 == t0 else c0 + (c1 - c0) * (when - t0) / (t1 - t0)


def steady_rows(sampler, start, end, first):
    """Return ``[(name, steady share of one core, start-up CPU s)]``, largest share first."""
    rows = []
    for pid in sampler.samples:
        name = sampler.names[pid]
        if name == 'cli':
            name = 'demo (preisach-ff)'
        share = (sampler.at(pid, end) - sampler.at(pid, start)) / (end - start)
        rows.append((name, share, sampler.at(pid, first)))
    rows.sort(key=lambda row: -row[1])
    return rows


def reference_window(path):
    """Return the first and last receive times (s) and the count of a run's ``/reference``."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        times = [m.log_time * 1e-9 for _, _, m in make_reader(f).iter_messages(
            topics=['/reference'], log_time_order=True)]
    return times[0], times[-1], len(times)
