"""
``preisach-ff demo``: the closed loop as ROS 2 processes on a private localhost domain.

The plant simulator, the compensator and (when available) the MCAP recorder
run as separate processes (logs in ``<out>/logs``); this process joins the
domain with a monitor node that collects ``reference``, ``commands``,
``compensator/state`` and ``output``.  Once every subscriber is matched the
reference generator runs; its exit with status 0 is the completion signal.
After a short drain the other processes are stopped with SIGINT, and the
collected samples -- the k-th reference, the k-th command, the k-th output,
checked against the state's stamps -- give ``<out>/metrics.json`` and the
figures, as ``preisach-ff simulate`` writes them for the offline loop, and
``<out>/samples.npz`` (the samples as seen on the wire: ``stamp_ns``, ``r``,
``u``, ``y_model``, ``y``, ``channels``).

Exit status: 0 on success, 1 when a node died, a wait timed out or samples
went unanswered, 2 for a bad parameters file.
"""

import os
import re
import sys
import time

import numpy as np

from ..core import signals
from ..experiment import build, contract, schema
from . import processes
from .report import print_summary, write_results

__all__ = ['add_arguments', 'run', 'DemoError']

#: Seconds to wait for nodes to come up and subscriptions to match.
GRAPH_TIMEOUT_S = 60.0
#: Seconds without a new message that end the drain after the run, and its bound.
DRAIN_QUIET_S, DRAIN_TIMEOUT_S = 1.0, 30.0
#: Reference queue of the compensator when the parameters file does not set one.
DEMO_REFERENCE_DEPTH = 1000


class DemoError(RuntimeError):
    """The demo failed (a node died, a timeout); the message says why."""


def add_arguments(parser):
    """Add the ``demo`` options ``--config`` and ``--out`` to an argparse parser."""
    parser.add_argument('--config', default=None,
                        help='ROS 2 parameters file (default: the package config/demo.yaml)')
    parser.add_argument('--out', default='demo', help='output directory (default demo)')
    return parser


def _node_argv(module, params_file, *extra):
    return [sys.executable, '-m', f'preisach_ff.ros.{module}', '--ros-args',
            '--params-file', params_file, *extra]


def _log_tail(path, lines=5):
    try:
        with open(path, errors='replace') as f:
            return ''.join(f.readlines()[-lines:]).rstrip()
    except OSError:
        return ''


def start_recorder(env, out_dir, config_path, logs):
    """
    Start the MCAP recorder writing into ``out_dir``; return the process.

    The recorder is started before the reference generator, stores the
    parameters file as metadata, and is stopped with SIGINT after the drain.
    """
    return processes.start(
        [sys.executable, '-m', 'preisach_ff.ros.recorder_node', '--ros-args',
         '-p', f'output:={out_dir}', '-p', f'experiment:={config_path}'],
        env, os.path.join(logs, 'recorder.log'))


def recording_path(log_path):
    """Return the ``.mcap`` path the recorder reported in its log, or None."""
    match = re.search(r'recording to (\S+\.mcap)', _log_tail(log_path, 1000))
    return match.group(1) if match else None


def _sets_reference_depth(path):
    import yaml
    with open(path) as f:
        doc = yaml.safe_load(f) or {}
    return any('reference_depth' in (body or {}).get('ros__parameters', {})
               for name, body in doc.items()
               if str(name).strip('/').split('/')[-1] in ('**', 'compensator'))


class _Monitor:
    """The demo's own rclpy node collecting the loop's topics."""

    TOPICS = ('reference', 'commands', 'compensator/state', 'output')

    def __init__(self, domain_id):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('demo_monitor', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.data = {topic: [] for topic in self.TOPICS}
        self.diagnostics = {}
        types = {'reference': JointState, 'commands': Float64MultiArray,
                 'compensator/state': JointState, 'output': JointState}
        self.subscriptions = {
            topic: self.node.create_subscription(
                types[topic], topic, self._store(self.data[topic], topic), qos)
            for topic in self.TOPICS}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    @staticmethod
    def _store(target, topic):
        if topic == 'commands':
            return lambda msg: target.append(list(msg.data))
        return lambda msg: target.append((msg.header.stamp.sec * 1_000_000_000
                                          + msg.header.stamp.nanosec,
                                          list(msg.name), list(msg.position)))

    def _on_diag(self, msg):
        for status in msg.status:
            self.diagnostics[status.hardware_id] = {kv.key: kv.value for kv in status.values}

    def counts(self):
        return tuple(len(self.data[t]) for t in self.TOPICS)

    def spin_until(self, predicate, timeout, alive=()):
        """Spin until ``predicate()``; raise DemoError on timeout or a dead process."""
        end = time.monotonic() + timeout
        while not predicate():
            for name, proc, log in alive:
                if proc.poll() is not None:
                    raise DemoError(f'{name} exited with status {proc.returncode}:\n'
                                    f'{_log_tail(log)}')
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def node_names(self):
        return {ns.rstrip('/') + '/' + name
                for name, ns in self.node.get_node_names_and_namespaces()}

    def matched_subscribers(self, node, topic):
        values = self.diagnostics.get(node, {})
        return int(values.get(f'subscribers.{topic}', 0))

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _arrays(mon, channels):
    """Pair the collected messages; return (stamps_ns, r, u, y_model, y, problems)."""
    refs, commands = mon.data['reference'], mon.data['commands']
    states, outputs = mon.data['compensator/state'], mon.data['output']
    problems = []
    counts = {'reference': len(refs), 'commands': len(commands), 'state': len(states),
              'output': len(outputs)}
    if len(set(counts.values())) != 1:
        problems.append('message counts differ: ' + ', '.join(
            f'{k} {v}' for k, v in counts.items()))
    stamps, r, u, y_model, y = contract.pair(refs, states, outputs, channels)
    unanswered = len(refs) - len(stamps)
    if unanswered:
        problems.append(f'{unanswered} reference samples got no state and output')
    return stamps, r, u, y_model, y, problems


def run(args):
    """Run the demo for parsed ``args`` (``config``, ``out``); return the exit status."""
    started = time.monotonic()
    config_path = os.path.abspath(args.config or schema.packaged_config('demo.yaml'))
    out_dir = os.path.abspath(args.out)
    try:
        params = schema.load_file(config_path)
    except schema.ConfigError as err:
        print(f'preisach-ff demo: bad parameter {err}', file=sys.stderr)
        return 2
    logs = os.path.join(out_dir, 'logs')
    os.makedirs(logs, exist_ok=True)
    domain = processes.pick_domain_id()
    env = processes.ros_environment(domain, os.path.join(out_dir, 'ros_home'))
    for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION'):
        os.environ[key] = env[key]   # this process's monitor joins the same domain
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ.setdefault('ROS_LOG_DIR', env['ROS_LOG_DIR'])
    print(f'demo: {config_path} on ROS domain {domain}; logs in {logs}')
    procs = {}
    mon = None
    try:
        mon = _Monitor(domain)
        status = _run_loop(params, config_path, out_dir, logs, env, procs, mon)
    except DemoError as err:
        print(f'preisach-ff demo: {err}', file=sys.stderr)
        status = 1
    finally:
        for name in ('reference_generator', 'compensator', 'plant_simulator', 'recorder'):
            if name in procs:
                processes.stop(procs[name][0])
        if mon is not None:
            mon.close()
    recorder = procs.get('recorder')
    if recorder is not None:
        path = recording_path(recorder[1])
        print(f'recording {path}' if path else
              f'recorder reported no file (exit {recorder[0].returncode}); see {recorder[1]}')
    print(f'demo wall time {time.monotonic() - started:.1f} s; results in {out_dir}')
    return status


def _run_loop(params, config_path, out_dir, logs, env, procs, mon):
    """Start the nodes, run the reference, write the results; return the exit status."""
    from ..experiment.simulation import Run, run_info

    def start(name, argv):
        log = os.path.join(logs, f'{name}.log')
        procs[name] = (processes.start(argv, env, log), log)
        return procs[name]

    comp_extra = [] if _sets_reference_depth(config_path) else [
        '-p', f'reference_depth:={DEMO_REFERENCE_DEPTH}']
    start('plant_simulator', _node_argv('plant_simulator_node', config_path))
    start('compensator', _node_argv('compensator_node', config_path, *comp_extra))
    procs['recorder'] = (start_recorder(env, out_dir, config_path, logs),
                         os.path.join(logs, 'recorder.log'))
    core = [(n, *procs[n]) for n in ('compensator', 'plant_simulator')]
    listeners = 2   # this monitor and the recorder
    ok = mon.spin_until(
        lambda: {'/compensator', '/plant_simulator'} <= mon.node_names(),
        GRAPH_TIMEOUT_S, core) and mon.spin_until(
        lambda: all(s.get_publisher_count() > 0 for t, s in mon.subscriptions.items()
                    if t != 'reference') and
        mon.matched_subscribers('/compensator', '/commands') >= 1 + listeners and
        mon.matched_subscribers('/plant_simulator', '/output') >= listeners,
        GRAPH_TIMEOUT_S, core)
    if not ok:
        raise DemoError('timed out waiting for the compensator and plant to connect; '
                        f'logs in {logs}')
    if procs['recorder'][0].poll() is not None:
        print(f'demo: the recorder exited ({procs["recorder"][0].returncode}):\n'
              f'{_log_tail(procs["recorder"][1])}', file=sys.stderr)
        listeners -= 1
    ref = params['reference_generator']
    t_run = time.monotonic()
    gen, gen_log = start('reference_generator', _node_argv(
        'reference_generator_node', config_path,
        '-p', f'min_subscribers:={1 + listeners}'))
    timeout = ref['start_delay'] + 3.0 * ref['duration'] + 90.0
    if not mon.spin_until(lambda: gen.poll() is not None, timeout, core):
        raise DemoError(f'the reference generator did not finish within {timeout:g} s; '
                        f'see {gen_log}')
    wall = time.monotonic() - t_run
    if gen.returncode != 0:
        raise DemoError(f'reference_generator exited with status {gen.returncode}:\n'
                        f'{_log_tail(gen_log)}')
    match = re.search(r'reference complete: (\d+) samples', _log_tail(gen_log, 50))
    total = int(match.group(1)) if match else None
    # Drain: until everything expected arrived, or nothing new for DRAIN_QUIET_S.
    end = time.monotonic() + DRAIN_TIMEOUT_S
    last, since = mon.counts(), time.monotonic()
    while time.monotonic() < end and time.monotonic() - since < DRAIN_QUIET_S:
        if total is not None and set(last) == {total}:
            break
        mon.executor.spin_once(timeout_sec=0.05)
        if mon.counts() != last:
            last, since = mon.counts(), time.monotonic()

    channels = params['compensator']['channels']
    stamps, r, u, y_model, y, problems = _arrays(mon, channels)
    if total is not None and len(mon.data['reference']) != total:
        problems.append(f'the monitor saw {len(mon.data["reference"])} of {total} references')
    if stamps.size < 2:
        raise DemoError('no complete samples collected: ' + '; '.join(problems))
    t = (stamps - stamps[0]) * 1e-9
    signal = build.build_signal(params['reference_generator'])
    frequency = signal.frequency(t) if isinstance(signal, signals.Chirp) else None
    info = run_info(params)
    loop = Run(list(channels), t, r, u, y_model, y, frequency, info, wall)
    counts = mon.counts()
    extra = {
        'wall_time_s': wall,
        'reference_messages': counts[0], 'command_messages': counts[1],
        'state_messages': counts[2], 'output_messages': counts[3],
        'reference_samples': total, 'domain_id': int(env['ROS_DOMAIN_ID']),
        'problems': problems,
    }
    results = write_results(out_dir, loop, config_path, extra=extra)
    np.savez(os.path.join(out_dir, 'samples.npz'), stamp_ns=stamps, r=r, u=u,
             y_model=y_model, y=y, channels=np.array(channels))
    print(f'{"topic":20s} {"messages":>9s}')
    for topic, count in zip(mon.TOPICS, counts):
        print(f'{topic:20s} {count:9d}')
    print_summary(results)
    print(f'run wall time {wall:.2f} s for {t[-1]:g} s of reference')
    for problem in problems:
        print(f'preisach-ff demo: {problem}', file=sys.stderr)
    return 1 if problems else 0
