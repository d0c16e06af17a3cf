#!/usr/bin/env python3
r"""
The whole loop at N channels: samples lost and CPU, end to end (real processes, real DDS).

For each channel count of ``--channels``: the loop of ``preisach-ff demo`` (the
compensator, and the test bench with reference generator, plant simulator and
recorder; :class:`preisach_ff.app.demo.ClosedLoop`) on ``--config`` with its
channels replaced by ``N`` channels ``ch0000 ..`` (one shared model), the
reference lasting ``--duration`` s at its rate.  ``--set NODE.PARAMETER=VALUE``
changes one parameter of a node's section (e.g. ``compensator.state_decimation=10``,
``recorder.compression=lz4``), as YAML.

Reported per run: the samples lost, counted two independent ways -- the
messages in the recording against the samples the generator published (every
reference, command and output; the state every ``state_decimation``-th), and the
nodes' own counters of their last ``/diagnostics`` in the recording (compensator
and plant ``lost`` and ``rejected``, the recorder's ``lost.<topic>``) -- and the
steady CPU of each process as a share of one core (``utime + stime`` sampled
every 50 ms, from ``--settle`` s after the first recorded reference to the last)
and their sum.  Prints a markdown table with the machine and its load average;
exit status 1 if a sample was lost.

Example::

    .venv/bin/python scripts/benchmark_channels.py --channels 10 100 --duration 60
    .venv/bin/python scripts/benchmark_channels.py --config config/deformable_mirror.yaml \\
        --channels 1000 --duration 60
"""

import argparse
import os
import sys
import tempfile

import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks import losses  # noqa: E402
from benchmarks.cpu import machine, reference_window, Sampler, steady_rows  # noqa: E402
from preisach_ff.app import demo, launch_support  # noqa: E402
from preisach_ff.experiment import build  # noqa: E402
from preisach_ff.experiment.contract import DIAGNOSTICS  # noqa: E402
from preisach_ff.io import recording  # noqa: E402


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--config', default=os.path.join(REPO, 'config', 'demo.yaml'),
                   help='parameters file (default config/demo.yaml)')
    p.add_argument('--channels', type=int, nargs='+', default=[10, 100, 1000],
                   help='channel counts (default 10 100 1000)')
    p.add_argument('--duration', type=float, default=60.0, help='reference length (s)')
    p.add_argument('--settle', type=float, default=2.0,
                   help='seconds after the first reference before the steady part')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAMETER=VALUE',
                   help='set a parameter of a node section (YAML value); repeatable')
    p.add_argument('--out', default=None, help='output directory (default a temp dir)')
    return p.parse_args(argv)


def write_config(args, channels, path):
    """Write ``--config`` with ``channels`` channels and the ``--set`` values to ``path``."""
    with open(args.config) as f:
        config = yaml.safe_load(f)
    config.setdefault('/**', {}).setdefault('ros__parameters', {})['channels'] = [
        f'ch{k:04d}' for k in range(channels)]
    config.setdefault('reference_generator', {}).setdefault('ros__parameters', {})
    config['reference_generator']['ros__parameters']['duration'] = float(args.duration)
    for item in args.set:
        key, _, value = item.partition('=')
        node, _, name = key.partition('.')
        config.setdefault(node, {}).setdefault('ros__parameters', {})[name] = \
            yaml.safe_load(value)
    with open(path, 'w') as f:
        yaml.safe_dump(config, f)
    return path


def recorded_counts(path):
    """Return ``{topic: messages}`` from the recording's summary."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    return {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}


def run(args, channels, out):
    """Run the loop at ``channels`` channels; return the table row's values."""
    os.makedirs(out, exist_ok=True)
    config = write_config(args, channels, os.path.join(out, f'loop{channels}.yaml'))
    checked = launch_support.check_closed_loop(config, 'false')
    params = checked.params
    loop = demo.ClosedLoop(checked.config, params, out, name=f'loop{channels}')
    with loop:
        loop.start()
        sampler = Sampler([proc.pid for proc, _ in loop.procs.values()])
        sampler.start()
        try:
            loop.run()
        finally:
            sampler.stop.set()
            sampler.join()
    first, last, _ = reference_window(loop.recording)
    rows = steady_rows(sampler, first + args.settle, last, first)
    expected = build.sample_count(params['reference_generator'])
    decimation = params['compensator']['state_decimation']
    counts = recorded_counts(loop.recording)
    missing = losses.missing(expected, decimation, counts)
    reports = recording.last_diagnostics(loop.recording)
    counters = {}
    for node, values in reports.items():
        name = node.rsplit('/', 1)[-1]
        counters.update({f'{name}.{k}': int(v) for k, v in values.items()
                         if k in ('lost', 'rejected') or k.startswith('lost./')})
    return dict(channels=channels, expected=expected, missing=missing, counters=counters,
                rows=rows, decimation=decimation, wall=loop.wall_time_s,
                load=os.getloadavg()[0], exit=loop.exit_codes,
                recorder=params.get('recorder', {}), diagnostics=DIAGNOSTICS in counts)


def main(argv=None):
    """Run the benchmark; return the exit status."""
    args = parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix='channels_')
    results = []
    for channels in args.channels:
        result = run(args, channels, os.path.join(out, f'n{channels}'))
        results.append(result)
        print(f'{channels} channels: missing {result["missing"]}, counters '
              f'{result["counters"]}, CPU '
              + ', '.join(f'{name} {share:.3f}' for name, share, _ in result['rows'])
              + f', load average after {result["load"]:.2f}', flush=True)
    print(f'\n{machine()}; 1 kHz, {args.duration:g} s per run; config {args.config}'
          + ''.join(f', {item}' for item in args.set) + '\n')
    print('| channels | samples | missing in the recording (ref/cmd/state/out) | '
          'nodes\' lost + rejected | compensator CPU | test_bench CPU | total CPU (cores) '
          '| load after |\n|---|---|---|---|---|---|---|---|')
    lost = 0
    for r in results:
        shares = {name: share for name, share, _ in r['rows']}
        m = r['missing']
        counted = sum(r['counters'].values())
        lost += sum(m.values()) + counted
        print(f'| {r["channels"]} | {r["expected"]} | {m["reference"]}/{m["commands"]}/'
              f'{m["state"]}/{m["output"]} | {counted} | {shares.get("compensator", 0):.3f} | '
              f'{shares.get("test_bench", 0):.3f} | **{sum(shares.values()):.3f}** | '
              f'{r["load"]:.2f} |')
    print(f'\nrecordings in {out}')
    return 1 if lost else 0


if __name__ == '__main__':
    sys.exit(main())
