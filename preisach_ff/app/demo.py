"""
``preisach-ff demo``: the closed loop as ROS 2 processes on a private localhost domain.

Two processes, each in the isolated environment of
:func:`~preisach_ff.app.processes.ros_environment` (a private ``ROS_DOMAIN_ID``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; logs in ``<out>/logs``): the
compensator under test, and the test bench (:mod:`preisach_ff.ros.test_bench`:
reference generator, plant simulator and the MCAP recorder writing
``<out>/demo.mcap``, composed in one process; with an ``online_identifier:``
section in the file the online identifier too, its files in ``<out>/identifier``).
This process joins no domain and
leaves its own environment alone.  Once every subscription is matched the bench
publishes the ``N = round(duration * rate) + 1`` reference samples, waits for the
``N`` outputs to be recorded, finalizes the recording and exits; the compensator
is stopped with SIGINT, and the recording is analyzed as ``preisach-ff analyze
--strict`` does: paired by stamp, every missing reference, command and output
counted.  ``<out>/metrics.json`` and the figures are those ``preisach-ff
simulate`` writes for the offline loop, plus the counts.

Exit status: 0 on success, 1 when a process died, a wait timed out or any sample
is missing (with the counts), 2 for a bad parameters file; stopped by SIGINT,
SIGTERM or SIGHUP, the demo stops its processes (their own clean stop: the
recording finalized) and exits with ``128 + signal`` (130, 143, 129) without
analyzing; its processes stop by themselves when the demo is killed
(:mod:`~preisach_ff.app.processes`).
"""

import os
import sys
import time

from ..experiment import params_file
from ..experiment.contract import TOPICS
from ..io.recording import read_run, RecordingError
from . import launch_support, processes
from .report import print_models, print_summary, write_results

__all__ = ['add_arguments', 'run', 'DemoError', 'ClosedLoop']

#: Seconds to wait for nodes to come up and subscriptions to match.
GRAPH_TIMEOUT_S = 60.0
#: The loop's processes, in the order their exit codes are reported (all are stopped at once).
STOP_ORDER = ('compensator', 'test_bench')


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
    The loop's processes: the compensator and the test bench.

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
        self.overrides = dict(overrides or {})
        reference = dict(params['reference_generator'],
                         **self.overrides.get('reference_generator', {}))
        # the generator waits for the whole loop, as closed_loop.launch.py sets it
        self.overrides['reference_generator'] = dict(
            launch_support.generator_waits({'reference_generator': reference},
                                           launch_support.loop_topics(True)),
            **self.overrides.get('reference_generator', {}))
        self.reference = reference
        self.identifier = params.get('online_identifier')
        from ..experiment import build     # here: the CLI's parser loads no numba
        self.expected = build.sample_count(reference)
        self.logs = os.path.join(out_dir, 'logs')
        os.makedirs(self.logs, exist_ok=True)
        self.recording = os.path.join(out_dir, f'{name}.mcap')
        self.domain = processes.pick_domain_id() if domain_id is None else int(domain_id)
        self.env = processes.ros_environment(self.domain, os.path.join(out_dir, 'ros_home'))
        self.procs, self.exit_codes = {}, {}
        self.wall_time_s = None

    def _start(self, name, module, sections, options=()):
        """Start ``python -m preisach_ff.ros.<module> [options]`` with the config, ``sections``."""
        files = [self.config_path]
        if sections:
            # A later parameters file wins for the node (a global -p would not).
            files.append(os.path.join(self.logs, f'{name}.overrides.yaml'))
            with open(files[-1], 'w') as f:
                params_file.dump_file({node: {'ros__parameters': values}
                                       for node, values in sections.items()}, f)
        log = os.path.join(self.logs, f'{name}.log')
        self.procs[name] = (processes.start(
            [sys.executable, '-m', f'preisach_ff.ros.{module}', *options, '--ros-args',
             *[arg for path in files for arg in ('--params-file', path)]],
            self.env, log), log)
        return self.procs[name][0]

    def _check_alive(self, name):
        proc, log = self.procs[name]
        if proc.poll() is not None:
            raise DemoError(f'{name} exited with status {proc.returncode}:\n{_log_tail(log)}')

    def start(self):
        """Start the compensator, then the test bench (it waits until all is matched)."""
        self._start('compensator', 'compensator_node',
                    {'compensator': self.overrides['compensator']}
                    if 'compensator' in self.overrides else {})
        bench = {node: dict(self.overrides.get(node, {}))
                 for node in ('reference_generator', 'plant_simulator')}
        bench['recorder'] = {'output': self.recording, 'experiment': self.config_path}
        options = []
        if self.identifier is not None:      # its files in <out>/identifier
            bench['online_identifier'] = {'out_dir': os.path.join(
                self.out_dir, self.identifier['out_dir'])}
            options.append('--identifier')
        self._start('test_bench', 'test_bench', bench, options)

    def run(self, poll=None):
        """Wait until the bench ends the run; ``poll()`` is called about every 0.2 s."""
        started = time.monotonic()
        bench = self.procs['test_bench'][0]
        timeout = GRAPH_TIMEOUT_S + self.reference['start_delay'] \
            + 3.0 * self.reference['duration'] + 90.0
        while bench.poll() is None:
            if time.monotonic() - started > timeout:
                raise DemoError(f'the test bench did not finish within {timeout:g} s; logs '
                                f'in {self.logs}')
            self._check_alive('compensator')
            if poll is not None:
                poll()
            time.sleep(0.2)
        self.wall_time_s = time.monotonic() - started
        self.exit_codes['test_bench'] = bench.returncode
        if bench.returncode:
            self._check_alive('test_bench')

    def stop(self):
        """Stop every process with SIGINT, all at once; return the exit codes (STOP_ORDER)."""
        names = [name for name in STOP_ORDER if name in self.procs]
        codes = processes.stop_all([self.procs[name][0] for name in names])
        self.exit_codes.update(zip(names, codes))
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
        with processes.supervising(), loop:
            loop.start()
            loop.run()
    except DemoError as err:
        print(f'preisach-ff demo: {err}', file=sys.stderr)
        return 1
    except processes.Stopped as stop:
        print(f'preisach-ff demo: {stop}: the loop\'s processes stopped (exit codes '
              f'{loop.exit_codes}); the recording of the run so far is {loop.recording}',
              file=sys.stderr)
        return stop.status
    status = report(loop, checked.config)
    print(f'demo wall time {time.monotonic() - started:.1f} s; results in {out_dir}')
    return status


def report(loop, config_path):
    """Analyze the loop's recording strictly, write and print the results; return the status."""
    try:
        run_ = read_run(loop.recording)
    except RecordingError as err:
        print(f'preisach-ff demo: {err}', file=sys.stderr)
        return 1
    counts = run_.source.counts
    extra = {'wall_time_s': loop.wall_time_s, 'reference_samples': loop.expected,
             **{f'{role}_messages': counts.get(topic.recorded, 0)
                for role, topic in TOPICS.items()},
             'domain_id': loop.domain,
             'exit_codes': loop.exit_codes, 'recording_path': loop.recording,
             **run_.accounting()}
    results = write_results(loop.out_dir, run_, config_path, extra=extra)
    print(f'{"topic":22s} {"recorded":>9s}')
    for topic in sorted(counts):
        print(f'{topic:22s} {counts[topic]:9d}')
    print_summary(results)
    print_models(run_)
    for line in run_.describe():
        print(line)
    print(f'run wall time {loop.wall_time_s:.2f} s for {run_.t[-1]:g} s of reference')
    print(f'recording {loop.recording}')
    p = run_.losses
    lost_references = loop.expected - p.references
    missing = lost_references + p.missing_commands + p.missing_outputs
    if run_.source.truncated:
        print(f'preisach-ff demo: the recording is truncated: {run_.source.truncated}',
              file=sys.stderr)
        return 1
    if missing:
        print(f'preisach-ff demo: {missing} of {loop.expected} samples missing (references '
              f'{lost_references}, commands {p.missing_commands}, outputs '
              f'{p.missing_outputs}; longest run of misses {p.longest_miss_run})',
              file=sys.stderr)
        return 1
    return 0
