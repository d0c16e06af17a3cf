#!/usr/bin/env python3
"""
Benchmark the compensator node on a 1 kHz reference stream (real processes, real DDS).

For each method (default implicit, then explicit with ``h = --max-step``) one
run in a private localhost domain: this process publishes ``--duration`` s of
the config's reference at ``--rate`` Hz on a strict stamp grid; the
compensator and a plain echo node (``test/helpers/echo_node.py``: republishes
each reference at once, same QoS and rclpy path) both answer every sample, and
this process keeps the middleware reception time of each answer.

Runs are made for each method and each channel count of ``--channels`` (N
channels ``c0 .. c{N-1}`` in one JointState, one shared density).

Reported per run: samples lost (published but not handled by the compensator,
from its ``/diagnostics``) and unanswered (no command received); the
compensator's compute time per message (``bank.update``; median, p99 and max
from its diagnostics histogram) and its whole-callback mean; end-to-end latency
from publishing a reference to receiving the command (and the echo), median and
p99, and the difference of the two p99s (target: within 0.3 ms); the CPU share
of one core that the compensator process and the echo process (what rclpy
itself costs at this rate) used while the stream ran.  Prints a markdown
table; exit status 1 if a sample was lost or unanswered.

Example::

    .venv/bin/python scripts/benchmark_ros.py --duration 20 --channels 1 10 100
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks.cpu import cpu_seconds  # noqa: E402
from preisach_ff.app import processes  # noqa: E402

ECHO = os.path.join(REPO, 'test', 'helpers', 'echo_node.py')


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--duration', type=float, default=60.0,
                   help='reference stream length per run (s, default 60)')
    p.add_argument('--rate', type=float, default=1000.0, help='reference rate (Hz)')
    p.add_argument('--config', default=os.path.join(REPO, 'config',
                                                    'paper_uniform_chirp.yaml'),
                   help='parameters file (default the paper chirp: mesh 400, discrete)')
    p.add_argument('--methods', nargs='+', default=['implicit', 'explicit'],
                   choices=['implicit', 'explicit', 'inverse'])
    p.add_argument('--channels', type=int, nargs='+', default=[1],
                   help='channel counts to run (default 1), e.g. 1 10 100')
    p.add_argument('--max-step', type=float, default=1e-5,
                   help='explicit internal step h (s, default 10 us)')
    p.add_argument('--startup', action='store_true',
                   help='instead: time from starting the compensator process to its first '
                        'command, with a cold (empty) and a warm compiled-kernel cache')
    p.add_argument('--domain-id', type=int,
                   help='ROS_DOMAIN_ID of every run (default: a free-looking one per run); '
                        'give one nobody else uses on this machine')
    p.add_argument('--keep', help='directory for logs and parameters files (default temp)')
    return p.parse_args(argv)


def write_params(path, source, method, max_step, duration, rate, channels=1):
    """Write the run's parameters file: ``source`` with the benchmark's overrides."""
    with open(source) as f:
        doc = yaml.safe_load(f)
    doc.setdefault('/**', {'ros__parameters': {}})['ros__parameters']['channels'] = [
        f'c{k}' for k in range(channels)]
    doc.setdefault('compensator', {'ros__parameters': {}})['ros__parameters'].update(
        method=method, max_step=max_step, reference_depth=1000)
    doc.setdefault('reference_generator', {'ros__parameters': {}})['ros__parameters'].update(
        duration=duration, rate=rate, start_delay=0.5, min_subscribers=3)
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f)


class Driver:
    """
    The reference stream and the answers' reception times, in this process.

    One loop sleeps until the next sample is due, publishes it and handles
    whatever waits on the subscriptions (raw, keeping only the middleware's
    reception timestamp from the message info, which does not depend on when a
    sample is handled), so this process costs little CPU next to the nodes under
    test.
    """

    def __init__(self, domain_id, signal, rate, duration, channels):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.rclpy, self.JointState = rclpy, JointState
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('benchmark_driver', context=self.context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.signal, self.rate, self.channels = signal, rate, list(channels)
        self.total = int(round(duration * rate)) + 1
        self.pub_ns, self.cmd_recv, self.echo_recv = [], [], []
        self.diagnostics = {}
        self.pub = self.node.create_publisher(JointState, 'reference', qos)
        self._taken = 0
        self.subs = [self.node.create_subscription(Float64MultiArray, topic,
                                                   self._receiver(target), qos, raw=True)
                     for topic, target in (('commands', self.cmd_recv),
                                           ('echo', self.echo_recv))]
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _receiver(self, target):
        """Return a callback keeping the middleware's reception time of each answer."""
        def receive(_, info):
            self._taken += 1
            target.append(info['received_timestamp'])
        return receive

    def _on_diag(self, msg):
        self._taken += 1
        for status in msg.status:
            self.diagnostics[status.hardware_id] = {kv.key: kv.value for kv in status.values}

    def poll(self):
        """Take every waiting answer (reception times) and diagnostics message."""
        while True:
            before = self._taken
            self.executor.spin_once(timeout_sec=0.0)
            if self._taken == before:
                return

    def stream(self):
        """Publish the samples on their grid (catching up by index), polling in between."""
        start = time.monotonic_ns()
        t0 = self.node.get_clock().now().nanoseconds
        n = len(self.channels)
        for k in range(self.total):
            due = start + round(k * 1e9 / self.rate)
            while time.monotonic_ns() < due:
                self.poll()
                time.sleep(max(0.0, (due - time.monotonic_ns()) * 1e-9 - 50e-6))
            msg = self.JointState(name=self.channels,
                                  position=[float(self.signal(k / self.rate))] * n)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
                t0 + round(k * 1e9 / self.rate), 10**9)
            self.pub_ns.append(time.time_ns())
            self.pub.publish(msg)

    def wait(self, predicate, timeout):
        """Poll until ``predicate()`` or ``timeout``; return ``predicate()``."""
        end = time.monotonic() + timeout
        while not predicate() and time.monotonic() < end:
            self.poll()
            time.sleep(0.01)
        return predicate()

    def close(self):
        """Destroy the node and its context."""
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _ms(values):
    return np.asarray(values, dtype=float) * 1e-6


def _stats(latency):
    if not latency.size:
        return float('nan'), float('nan')
    return float(np.median(latency)), float(np.percentile(latency, 99))


def run_once(method, channels, args, work):
    """Run one benchmark; return a dict of results."""
    from preisach_ff.experiment import build, params_file

    tag = f'{method}_{channels}'
    params = os.path.join(work, f'{tag}.yaml')
    write_params(params, args.config, method, args.max_step, args.duration, args.rate,
                 channels)
    values = params_file.load_config(params)
    domain = args.domain_id or processes.pick_domain_id()
    env = processes.ros_environment(domain, os.path.join(work, f'ros_home_{tag}'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_LOG_DIR', env['ROS_LOG_DIR'])
    drv = Driver(domain, build.build_signal(values['reference_generator']), args.rate,
                 args.duration, values['compensator']['channels'])
    procs = []
    try:
        for name, argv in (('compensator', ['-m', 'preisach_ff.ros.compensator_node', '--ros-args',
                                            '--params-file', params]),
                           ('echo', [ECHO])):
            procs.append(processes.start([sys.executable, *argv], env,
                                         os.path.join(work, f'{tag}_{name}.log')))
        if not drv.wait(lambda: drv.pub.get_subscription_count() >= 2 and all(
                s.get_publisher_count() > 0 for s in drv.subs), 60):
            raise RuntimeError(f'nodes did not come up; logs in {work}')
        drv.wait(lambda: False, 1.0)   # let discovery settle
        cpu = [cpu_seconds(proc.pid) for proc in procs]
        wall = time.monotonic()
        drv.stream()
        wall = time.monotonic() - wall
        cpu = [(cpu_seconds(proc.pid) - c) / wall for proc, c in zip(procs, cpu)]
        drv.wait(lambda: min(len(drv.cmd_recv), len(drv.echo_recv)) >= drv.total, 30)
        drv.diagnostics.pop('/compensator', None)
        drv.wait(lambda: '/compensator' in drv.diagnostics, 5)
        diag = drv.diagnostics.get('/compensator', {})
    finally:
        for proc in procs:
            processes.stop(proc)
        drv.close()

    published = len(drv.pub_ns)
    pub = np.asarray(drv.pub_ns, dtype=np.int64)
    n, m = min(published, len(drv.cmd_recv)), min(published, len(drv.echo_recv))
    lat = _ms(np.asarray(drv.cmd_recv[:n], dtype=np.int64) - pub[:n])
    echo = _ms(np.asarray(drv.echo_recv[:m], dtype=np.int64) - pub[:m])
    np.savez(os.path.join(work, f'{tag}_latency.npz'), latency_ms=lat, echo_ms=echo,
             publish_ns=pub)
    handled = int(diag.get('handled', -1))
    label = method if method != 'explicit' else f'explicit (h={args.max_step * 1e6:g} us)'
    return {
        'method': label, 'channels': channels, 'cpu': cpu, 'published': published,
        'lost': published - handled if handled >= 0 else None,
        'unanswered': published - len(drv.cmd_recv), 'echo_missing': published - m,
        'compute_p50': float(diag.get('compute_ms_p50', 'nan')),
        'compute_p99': float(diag.get('compute_ms_p99', 'nan')),
        'compute_max': float(diag.get('compute_ms_max', 'nan')),
        'handle_mean': float(diag.get('handle_ms_mean', 'nan')),
        'latency': _stats(lat), 'echo': _stats(echo),
        'gaps': diag.get('gaps'), 'rejected': diag.get('rejected'),
    }


def startup_once(cache_dir, args, work, tag):
    """Seconds from starting the compensator process to receiving its first command."""
    params = os.path.join(work, f'startup_{tag}.yaml')
    write_params(params, args.config, args.methods[0], args.max_step, 1.0, args.rate)
    domain = args.domain_id or processes.pick_domain_id()
    env = processes.ros_environment(domain, os.path.join(work, f'ros_home_{tag}'))
    env['NUMBA_CACHE_DIR'] = cache_dir
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_LOG_DIR', env['ROS_LOG_DIR'])
    drv = Driver(domain, lambda t: 0.1, args.rate, 1.0, ['c0'])
    start = time.monotonic()
    proc = processes.start([sys.executable, '-m', 'preisach_ff.ros.compensator_node',
                            '--ros-args', '--params-file', params], env,
                           os.path.join(work, f'startup_{tag}.log'))
    try:
        while not drv.cmd_recv and time.monotonic() - start < 300:
            msg = drv.JointState(name=['c0'], position=[0.1])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
                drv.node.get_clock().now().nanoseconds, 10**9)
            drv.pub.publish(msg)
            drv.wait(lambda: bool(drv.cmd_recv), 0.005)
        return time.monotonic() - start if drv.cmd_recv else float('nan')
    finally:
        processes.stop(proc)
        drv.close()


def startup(args, work):
    """Print the start-up table: cold cache (first run after install), then warm."""
    cache = os.path.join(work, 'numba_cache')
    lines = ['| kernel cache | process start to first command (s) |', '|---|---:|']
    for tag in ('cold', 'warm', 'warm'):
        lines.append(f'| {tag} | {startup_once(cache, args, work, tag):.2f} |')
    print('\n'.join(lines))


def table(results, args):
    """Return the markdown table of the results."""
    lines = [
        f'{args.duration:g} s at {args.rate:g} Hz, config {os.path.basename(args.config)}, '
        f'{os.cpu_count()} CPUs',
        '',
        '| method | channels | samples | lost | unanswered | compute p50 / p99 / max (ms) '
        '| callback mean (ms) | latency p50 / p99 (ms) | echo p50 / p99 (ms) '
        '| p99 - echo p99 (ms) | CPU compensator / echo (% of a core) |',
        '|---|---:|---|---|---|---|---|---|---|---|---|',
    ]
    for r in results:
        (l50, l99), (e50, e99) = r['latency'], r['echo']
        lines.append(
            f'| {r["method"]} | {r["channels"]} | {r["published"]} | {r["lost"]} '
            f'| {r["unanswered"]} '
            f'| {r["compute_p50"]:.3f} / {r["compute_p99"]:.3f} / {r["compute_max"]:.2f} '
            f'| {r["handle_mean"]:.3f} | {l50:.3f} / {l99:.3f} | {e50:.3f} / {e99:.3f} '
            f'| {l99 - e99:+.3f} | {100 * r["cpu"][0]:.0f} / {100 * r["cpu"][1]:.0f} |')
    return '\n'.join(lines)


def main(argv=None):
    """Run the benchmarks and print the table; exit 1 if samples were lost."""
    args = parse_args(argv)
    work = args.keep or tempfile.mkdtemp(prefix='benchmark_ros_')
    os.makedirs(work, exist_ok=True)
    if args.startup:
        startup(args, work)
        return 0
    results = []
    for channels in args.channels:
        for method in args.methods:
            print(f'running {method}, {channels} channel(s) for {args.duration:g} s ...',
                  file=sys.stderr, flush=True)
            results.append(run_once(method, channels, args, work))
    print(table(results, args))
    print(f'\nlogs in {work}', file=sys.stderr)
    return 0 if all(r['lost'] == 0 and r['unanswered'] == 0 and r['echo_missing'] == 0
                    for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
