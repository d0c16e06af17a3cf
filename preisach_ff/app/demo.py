"""
``preisach-ff demo``: the closed loop as ROS 2 processes on a private localhost domain.

The plant simulator, the compensator and the MCAP recorder (writing
``<out>/demo.mcap``) run as separate processes (logs in ``<out>/logs``), all in
the isolated environment of :func:`~preisach_ff.app.processes.ros_environment`
(a private ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``); so
does the monitor (:mod:`preisach_ff.app.monitor`), the one ROS participant the
demo adds.  This process joins no domain and leaves its own environment alone.
Once the monitor reports every publisher matched, the reference generator
publishes its ``N = round(duration * rate) + 1`` samples (the parameters say how
many) and exits; the monitor counts the outputs until all ``N`` arrived (or
none for a second), the nodes are stopped with SIGINT, the recorder finalizes
its file, and the recording is analyzed as ``preisach-ff analyze --strict``
does: paired by stamp, every missing reference, command and output counted.
``<out>/metrics.json`` and the figures are those ``preisach-ff simulate``
writes for the offline loop, plus the counts.

Exit status: 0 on success, 1 when a node died, a wait timed out or any sample
is missing (with the counts), 2 for a bad parameters file.
"""

import os
import selectors
import subprocess
import sys
import time

from ..experiment import build, schema
from ..experiment.contract import TOPICS
from ..io import run_reader
from . import launch_support, processes
from .report import print_summary, write_results

__all__ = ['add_arguments', 'run', 'DemoError', 'ClosedLoop']

#: Seconds to wait for nodes to come up and subscriptions to match.
GRAPH_TIMEOUT_S = 60.0
#: Seconds without a new output that end the drain after the run, and its bound.
DRAIN_QUIET_S, DRAIN_TIMEOUT_S = 1.0, 30.0
#: Order in which the loop's nodes are stopped (the recorder last: it drains).
STOP_ORDER = ('reference_generator', 'compensator', 'plant_simulator', 'recorder')


class DemoError(RuntimeError):
    """The demo failed (a node died, a timeout); the message says why."""


def add_arguments(parser):
    """Add the ``demo`` options ``--config``, ``--out`` and ``--domain-id`` to a parser."""
    parser.add_argument('--config', default=None,
                        help='ROS 2 parameters file (default: the package config/demo.yaml)')
    parser.add_argument('--out', default='demo', help='output directory (default demo)')
    parser.add_argument('--domain-id', type=ros_domain_id, metavar='ID',
                        help='ROS_DOMAIN_ID of the loop, 1..'
                        f'{processes.MAX_DOMAIN_ID} (default: a free pick)')
    return parser


def ros_domain_id(text):
    """Return the ``--domain-id`` value (ValueError outside ``1..MAX_DOMAIN_ID``)."""
    value = int(text)
    if not 1 <= value <= processes.MAX_DOMAIN_ID:
        raise ValueError(text)
    return value


def _log_tail(path, lines=5):
    try:
        with open(path, errors='replace') as f:
            return ''.join(f.readlines()[-lines:]).rstrip()
    except OSError:
        return ''


class ClosedLoop:
    """
    The loop's processes: plant, compensator, recorder, monitor, reference generator.

    Parameters
    ----------
    config_path : str
        The checked parameters file every node reads.
    params : dict
        Its validated parameters (:func:`~preisach_ff.app.launch_support.check_config`).
    out_dir : str
        Directory of the recording ``<out_dir>/<name>.mcap`` and of ``logs/``.
    overrides : dict, optional
        ``{node: {parameter: value}}`` given to the node in a second parameters file,
        e.g. a longer duration.
    name : str
        File name of the recording, without ``.mcap``.
    domain_id : int, optional
        The loop's ``ROS_DOMAIN_ID``; default :func:`~preisach_ff.app.processes.pick_domain_id`.

    """

    def __init__(self, config_path, params, out_dir, overrides=None, name='demo',
                 domain_id=None):
        self.config_path, self.out_dir = config_path, out_dir
        self.overrides = overrides or {}
        reference = dict(params['reference_generator'],
                         **self.overrides.get('reference_generator', {}))
        self.reference = reference
        self.expected = build.sample_count(reference)
        self.logs = os.path.join(out_dir, 'logs')
        os.makedirs(self.logs, exist_ok=True)
        self.recording = os.path.join(out_dir, f'{name}.mcap')
        self.domain = processes.pick_domain_id() if domain_id is None else int(domain_id)
        self.env = processes.ros_environment(self.domain, os.path.join(out_dir, 'ros_home'))
        self.procs, self.exit_codes = {}, {}
        self.monitor = None
        self.monitor_outputs = None
        self.wall_time_s = None

    def _start(self, name, argv):
        log = os.path.join(self.logs, f'{name}.log')
        self.procs[name] = (processes.start(argv, self.env, log), log)
        return self.procs[name][0]

    def _node(self, name, module, **values):
        files = [self.config_path]
        values = {**self.overrides.get(name, {}), **values}
        if values:
            # A later parameters file wins for the node (a global -p would not).
            files.append(os.path.join(self.logs, f'{name}.overrides.yaml'))
            with open(files[-1], 'w') as f:
                schema.dump_file({name: {'ros__parameters': values}}, f)
        return self._start(name, [
            sys.executable, '-m', f'preisach_ff.ros.{module}', '--ros-args',
            *[arg for path in files for arg in ('--params-file', path)]])

    def _check_alive(self):
        for name, (proc, log) in self.procs.items():
            if name != 'reference_generator' and proc.poll() is not None:
                raise DemoError(f'{name} exited with status {proc.returncode}:\n'
                                f'{_log_tail(log)}')

    def _monitor_line(self, timeout):
        """Return the monitor's next stdout line, checking the nodes meanwhile."""
        selector = selectors.DefaultSelector()
        selector.register(self.monitor.stdout, selectors.EVENT_READ)
        end = time.monotonic() + timeout
        try:
            while time.monotonic() < end:
                self._check_alive()
                if selector.select(timeout=0.2):
                    line = self.monitor.stdout.readline()
                    if not line:
                        raise DemoError(f'the monitor exited ({self.monitor.wait()}):\n'
                                        f'{_log_tail(self.monitor.stderr_log)}')
                    return line.strip()
        finally:
            selector.close()
        raise DemoError(f'the monitor did not answer within {timeout:g} s; logs in '
                        f'{self.logs}')

    def start(self):
        """Start plant, compensator, recorder and the monitor; wait until all is matched."""
        self._node('plant_simulator', 'plant_simulator_node')
        self._node('compensator', 'compensator_node')
        self._start('recorder', [
            sys.executable, '-m', 'preisach_ff.ros.recorder_node', '--ros-args',
            '-p', f'output:={self.recording}', '-p', f'experiment:={self.config_path}'])
        stderr_log = os.path.join(self.logs, 'monitor.log')
        with open(stderr_log, 'wb') as err:
            self.monitor = subprocess.Popen(
                [sys.executable, '-m', 'preisach_ff.app.monitor',
                 '--expect', str(self.expected), '--quiet', str(DRAIN_QUIET_S),
                 '--timeout', str(GRAPH_TIMEOUT_S),
                 '--wait', '/compensator', '/commands', '2',            # plant, recorder
                 '--wait', '/compensator', '/compensator/state', '1',   # recorder
                 '--wait', '/plant_simulator', '/output', '2'],         # recorder, monitor
                env=self.env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                text=True, start_new_session=True)
        self.monitor.stderr_log = stderr_log
        if self._monitor_line(GRAPH_TIMEOUT_S + 10.0) != 'ready':
            raise DemoError(f'unexpected monitor output; see {stderr_log}')

    def run_reference(self, poll=None):
        """Run the reference generator to its end; ``poll()`` is called about every 0.2 s."""
        started = time.monotonic()
        generator = self._node('reference_generator', 'reference_generator_node',
                               min_subscribers=2)   # the compensator and the recorder
        timeout = self.reference['start_delay'] + 3.0 * self.reference['duration'] + 90.0
        end = started + timeout
        while generator.poll() is None:
            if time.monotonic() > end:
                raise DemoError(f'the reference generator did not finish within {timeout:g} s')
            self._check_alive()
            if poll is not None:
                poll()
            time.sleep(0.2)
        self.wall_time_s = time.monotonic() - started
        if generator.returncode != 0:
            raise DemoError(f'reference_generator exited with status {generator.returncode}:\n'
                            f'{_log_tail(self.procs["reference_generator"][1])}')
        try:
            self.monitor.stdin.close()      # the monitor stops once the outputs stop
        except BrokenPipeError:             # it already counted every output and exited
            pass
        line = self._monitor_line(DRAIN_TIMEOUT_S)
        self.monitor_outputs = int(line.split()[1]) if line.startswith('outputs ') else None
        try:
            self.monitor.wait(timeout=DRAIN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass                            # stop() interrupts it

    def stop(self):
        """Stop every process with SIGINT (in :data:`STOP_ORDER`); return the exit codes."""
        if self.monitor is not None:
            processes.stop(self.monitor)
        for name in STOP_ORDER:
            if name in self.procs:
                self.exit_codes[name] = processes.stop(self.procs[name][0])
        return self.exit_codes

    def __enter__(self):
        """Return the loop (its processes are started by :meth:`start`)."""
        return self

    def __exit__(self, *exc_info):
        """Stop every process."""
        self.stop()


def run(args):
    """Run the demo for parsed ``args`` (``config``, ``out``); return the exit status."""
    started = time.monotonic()
    config_path = os.path.abspath(args.config) if args.config else None
    try:
        checked = launch_support.check_closed_loop(config_path, 'false')
    except launch_support.LaunchError as err:
        print(f'preisach-ff demo: {err}', file=sys.stderr)
        return 2
    out_dir = os.path.abspath(args.out)
    loop = ClosedLoop(checked.config, checked.params, out_dir,
                      domain_id=getattr(args, 'domain_id', None))
    print(f'demo: {checked.config} on ROS domain {loop.domain}; logs in {loop.logs}')
    try:
        with loop:
            loop.start()
            loop.run_reference()
    except DemoError as err:
        print(f'preisach-ff demo: {err}', file=sys.stderr)
        return 1
    if loop.exit_codes.get('recorder') != 0:
        print(f'preisach-ff demo: the recorder exited with status '
              f'{loop.exit_codes.get("recorder")}; see {loop.procs["recorder"][1]}',
              file=sys.stderr)
        return 1
    status = report(loop, checked.config)
    print(f'demo wall time {time.monotonic() - started:.1f} s; results in {out_dir}')
    return status


def report(loop, config_path):
    """Analyze the loop's recording strictly, write and print the results; return the status."""
    try:
        replay = run_reader.replay(loop.recording)
    except run_reader.RecordingError as err:
        print(f'preisach-ff demo: {err}', file=sys.stderr)
        return 1
    counts = replay.recording.counts
    extra = {'wall_time_s': loop.wall_time_s, 'reference_samples': loop.expected,
             **{f'{role}_messages': counts.get(topic.recorded, 0)
                for role, topic in TOPICS.items()},
             'monitor_outputs': loop.monitor_outputs, 'domain_id': loop.domain,
             'exit_codes': loop.exit_codes, 'recording_path': loop.recording,
             **replay.report()}
    results = write_results(loop.out_dir, replay.run, config_path, extra=extra)
    print(f'{"topic":22s} {"recorded":>9s}')
    for topic in sorted(counts):
        print(f'{topic:22s} {counts[topic]:9d}')
    print(f'{"output (monitor)":22s} {loop.monitor_outputs!s:>9s}')
    print_summary(results)
    for line in replay.describe():
        print(line)
    print(f'run wall time {loop.wall_time_s:.2f} s for {replay.run.t[-1]:g} s of reference')
    print(f'recording {loop.recording}')
    p = replay.pairing
    lost_references = loop.expected - p.references
    missing = lost_references + p.missing_commands + p.missing_outputs
    if missing:
        print(f'preisach-ff demo: {missing} of {loop.expected} samples missing (references '
              f'{lost_references}, commands {p.missing_commands}, outputs '
              f'{p.missing_outputs}; longest run of misses {p.longest_miss_run})',
              file=sys.stderr)
        return 1
    return 0
