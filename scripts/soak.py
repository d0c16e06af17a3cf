#!/usr/bin/env python3
"""
Soak the full closed loop at 1 kHz under a CPU hog on every core.

Runs plant simulator, compensator, recorder and reference generator as
``preisach-ff demo`` does (:class:`preisach_ff.app.demo.ClosedLoop`, a private
localhost domain) for ``--duration`` seconds of reference (default 600) while
one busy-loop process per core (``--hogs``, default all cores) runs; each hog
stops by itself after the run's time bound and is killed at the end at the
latest (it only computes: no file, no network).

Prints, per topic: messages published (the generator's samples; the
compensator's and the plant's ``handled`` from their last ``/diagnostics``),
recorded, lost by the recorder, late (receive time minus stamp above
``--late-ms``) and that latency's p50/p99/max; the peak memory (``VmHWM``
from ``/proc``, sampled while running) of every process; the tracking error;
and the samples lost, once from the recorded stamps (a sample lacking its
reference, state or output, counted once; it must lie between what the nodes'
diagnostics say the loop lost and that plus what the recorder lost) and once as
``analyze`` counts them (references, commands, outputs missing), with whether
the two agree.  Exit
status 1 when anything was lost or the two accounts disagree; stopped by SIGINT,
SIGTERM or SIGHUP it stops the loop and the hogs and exits with ``128 + signal``;
killed, its processes stop by themselves (:mod:`preisach_ff.app.processes`).

Example::

    .venv/bin/python scripts/soak.py --duration 120
"""

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks import hogs  # noqa: E402
from preisach_ff.app import demo, launch_support, processes  # noqa: E402
from preisach_ff.experiment.contract import TOPICS  # noqa: E402
from preisach_ff.io import cdr, recording  # noqa: E402


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--duration', type=float, default=600.0,
                   help='reference length (s, default 600 = 10 min)')
    p.add_argument('--config', default=os.path.join(REPO, 'config', 'demo.yaml'),
                   help='parameters file (default config/demo.yaml; its duration is '
                   'replaced by --duration)')
    p.add_argument('--hogs', type=int, default=os.cpu_count(),
                   help='CPU hog processes (default one per core; 0 for none)')
    p.add_argument('--late-ms', type=float, default=10.0,
                   help='receive time minus stamp that counts as late (ms, default 10)')
    p.add_argument('--out', default=os.path.join(REPO, 'build', 'soak'),
                   help='directory of the recording and logs (default build/soak)')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free pick)')
    return p.parse_args(argv)


def peak_memory_kib(pid):
    """Return the peak resident memory ``VmHWM`` (KiB) of a running process, or None."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmHWM:'):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def stamps(path, topics):
    """Return ``{topic: [(receive time, header stamp), ...]}`` (ns) as recorded."""
    return recording.read_messages(path, topics, {
        topic: lambda data, general: cdr.header_stamp_ns(data) for topic in topics})[1]


def latencies(messages):
    """Return ``{topic: receive time minus header stamp (ms) per message}`` of :func:`stamps`."""
    return {topic: np.array([(log_time - stamp) * 1e-6 for log_time, stamp in values
                             if stamp is not None])
            for topic, values in messages.items()}


def samples_lost(expected, messages, topics):
    """
    Return the samples of ``expected`` lacking any of ``topics``' messages, by their stamps.

    A sample is lost once however many of its messages are missing (a stall of the
    recorder can drop the state and the output of one sample): the per-message
    counts of the table above add those twice.
    """
    complete = None
    for topic in topics:
        seen = {stamp for _, stamp in messages.get(topic, ()) if stamp is not None}
        complete = seen if complete is None else complete & seen
    return expected - len(complete or ())


def _lost(values):
    return sum(int(v) for k, v in values.items() if k.startswith('lost.'))


def main(argv=None):
    """Run the soak; return the exit status."""
    args = parse_args(argv)
    config = os.path.abspath(args.config)
    params = launch_support.check_config(config)
    out = os.path.abspath(args.out)
    overrides = {'reference_generator': {'duration': float(args.duration)}}
    loop = demo.ClosedLoop(config, params, out, overrides, name='soak',
                           domain_id=args.domain_id)
    deadline = time.time() + args.duration + demo.GRAPH_TIMEOUT_S + 120.0
    peaks = {}

    def sample():
        for name, (proc, _) in loop.procs.items():
            if proc is not None and proc.poll() is None:
                kib = peak_memory_kib(proc.pid)
                if kib is not None:
                    peaks[name] = max(peaks.get(name, 0), kib)

    print(f'soak: {args.duration:g} s at {loop.reference["rate"]:g} Hz ({loop.expected} '
          f'samples), {args.hogs} CPU hogs, domain {loop.domain}; logs in {loop.logs}')
    started = time.monotonic()
    failure = None
    try:
        with processes.supervising():
            with loop:
                loop.start()
                with hogs.running(args.hogs, deadline):
                    loop.run(poll=sample)   # the bench ends after the nodes' final reports
    except demo.DemoError as err:
        print(f'soak: {err}; reporting what was recorded', file=sys.stderr)
        failure = err
    except processes.Stopped as stop:
        print(f'soak: {stop}: the loop and the hogs stopped (exit codes {loop.exit_codes}); '
              f'the recording so far is {loop.recording}', file=sys.stderr)
        return stop.status
    print(f'wall time {time.monotonic() - started:.1f} s; exit codes {loop.exit_codes}')
    try:
        recorded = recording.read_run(loop.recording)
    except recording.RecordingError as err:
        print(f'soak: no run to report: {err}\nexit codes {loop.exit_codes}', file=sys.stderr)
        return 1
    counts = recorded.source.counts
    diagnostics = recording.last_diagnostics(loop.recording)
    comp, plant = (diagnostics.get(node, {}) for node in ('/compensator', '/plant_simulator'))
    handled_c, handled_p = (int(d.get('handled', 0)) for d in (comp, plant))
    # What each producer published: the generator every sample, the compensator a command
    # and a state per handled reference, the plant an output per handled command.
    published = {TOPICS['reference'].recorded: loop.expected,
                 TOPICS['commands'].recorded: handled_c, TOPICS['state'].recorded: handled_c,
                 TOPICS['output'].recorded: handled_p}
    stamped = [TOPICS[role].recorded for role in ('reference', 'state', 'output')]
    messages = stamps(loop.recording, stamped)
    late = latencies(messages)
    recorder = diagnostics.get('/recorder', {})
    print(f'\n| topic | published | recorded | lost by the recorder (its diagnostics: grid '
          f'holes) | late (> {args.late_ms:g} ms) | receive - stamp p50 / p99 / '
          'max (ms) |\n|---|---|---|---|---|---|')
    recorder_lost = {}
    for topic, sent in published.items():
        n = counts.get(topic, 0)
        recorder_lost[topic] = sent - n
        told = recorder.get(f'lost.{topic}', '?')
        cells = ['-', '-']
        if topic in late and late[topic].size:
            ms = late[topic]
            cells = [str(int(np.sum(ms > args.late_ms))),
                     ' / '.join(f'{v:.2f}' for v in np.percentile(ms, [50, 99, 100]))]
        print(f'| `{topic}` | {sent} | {n} | {sent - n} ({told}) | {cells[0]} | {cells[1]} |')
    print('\n| process | peak memory VmHWM (MiB) |\n|---|---|')
    for name, kib in sorted(peaks.items()):
        print(f'| {name} | {kib / 1024:.0f} |')
    m = recorded.metrics()
    print(f'\ntracking error (after settling, as simulate reports it): max |r - y| '
          f'{m["max_abs_error"]:.3e}, rms {m["rms_error"]:.3e}, max |r - y*| '
          f'{m["model_max_abs_error"]:.3e} over {m["samples"]} samples')

    print('\nanalyze: ' + '; '.join(recorded.describe()))
    for node in ('/compensator', '/plant_simulator', '/recorder'):
        values = diagnostics.get(node)
        shown = {k: v for k, v in (values or {}).items()
                 if k in ('handled', 'rejected', 'gaps') or k.startswith(('lost', 'late'))}
        print(f'diagnostics {node}: ' + (', '.join(f'{k} {v}' for k, v in shown.items())
                                         if values is not None else 'none recorded'))
    p = recorded.losses
    analyzed = (loop.expected - p.references) + p.missing_commands + p.missing_outputs
    in_loop = {'compensator (references not handled)': loop.expected - handled_c,
               'plant simulator (commands not handled)': handled_c - handled_p}
    by_recorder = sum(recorder_lost[t] for t in stamped)   # the recorded /commands: not analyzed
    # Per sample, from the recorded stamps (not through analyze's pairing): what the loop
    # lost (the diagnostics) plus what the recorder lost, a sample counted once.
    explained = samples_lost(loop.expected, messages, stamped)
    consistent = (sum(in_loop.values()) <= explained
                  <= sum(in_loop.values()) + by_recorder)
    print('\n| samples lost | count | holes in its input stream (diagnostics lost.*, '
          'upstream losses included) |\n|---|---|---|')
    for (label, count), values in zip(in_loop.items(), (comp, plant)):
        print(f'| by the {label}, from the diagnostics | {count} | {_lost(values)} |')
    print(f'| by the recorder (reference, state, output messages: published - recorded) | '
          f'{by_recorder} | - |')
    print(f'| samples lacking a recorded reference, state or output (by stamp; between the '
          f'loop\'s {sum(in_loop.values())} and that plus the recorder\'s {by_recorder}: '
          f'{"yes" if consistent else "NO"}) | {explained} | - |')
    print(f'| analyze: references {loop.expected - p.references}, commands '
          f'{p.missing_commands}, outputs {p.missing_outputs} | {analyzed} | - |')
    agree = analyzed == explained and consistent
    print(('the two accounts agree' if agree else 'the two accounts DISAGREE') +
          f'; lost {analyzed} of {loop.expected} samples, longest run {p.longest_miss_run}')
    return 0 if analyzed == 0 and agree and failure is None else 1


if __name__ == '__main__':
    sys.exit(main())
