"""
Benchmark of ``preisach-ff identify --jobs``: a many-channel record on one and several processes.

Makes the record with ``preisach-ff simulate`` of a FORC identification config of
``--channels`` channels (``config/identify_forc.yaml``'s plant,
``config/identify_plant.npy``, each channel its own output noise, ``--duration``
s at 1 kHz, ``--levels`` reversal levels), then runs ``preisach-ff identify
run.mcap --out OUT --jobs N`` for every N of ``--jobs`` (default 1 and the
cores here), ``--rounds`` times, interleaved (the order reversed every other
round, so a change of the machine's load falls on both), each into the same
``OUT`` (the files name their own paths), then moved aside.  Printed per run:
the wall time, the CPU time of the process and its children, the peak of the
summed RSS and PSS of the process tree (children included; sampled from
``/proc`` every :data:`SAMPLE_S` s: PSS counts a page shared by the workers, the
mapped record, once) and the load average at the start; then per N the time
ratio to ``--jobs 1`` (the median over the rounds) and whether the files are
those of ``--jobs 1``: every file byte for byte, ``metrics.json`` after dropping
``wall_time_s`` (the fit's own wall time, different from run to run).
"""

import argparse
import filecmp
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import yaml

from benchmarks.cpu import children, cpu_model

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Period of the memory samples of the process tree (s).
SAMPLE_S = 0.2
#: The keys of ``metrics.json`` that differ from run to run (timing).
TIMING_KEYS = ('wall_time_s',)


def write_config(path, channels, duration, levels):
    """Write an open-loop FORC identification config of ``channels`` channels."""
    names = [f'act{k:03d}' for k in range(channels)]
    doc = {
        '/**': {'ros__parameters': {'channels': names}},
        'reference_generator': {'ros__parameters': {
            'signal': 'forc', 'publish_as': 'command', 'forc_levels': levels,
            'amplitude': 1.0, 'rate': 1000.0, 'duration': duration}},
        'plant_simulator': {'ros__parameters': {
            'mesh': 40, 'mode': 'continuous',
            'density': os.path.join(ROOT, 'config', 'identify_plant.npy'),
            'input_range': [-1.0, 1.0], 'output_range': [-0.8, 1.2], 'noise_std': 0.001}},
    }
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f, default_flow_style=None, width=99)
    return names


def _command(*args):
    return [sys.executable, '-m', 'preisach_ff.app.cli', *args]


def _memory(pids):
    """Return the summed RSS and PSS (MB) of ``pids`` (``/proc/<pid>/smaps_rollup``)."""
    rss = pss = 0
    for pid in pids:
        try:
            with open(f'/proc/{pid}/smaps_rollup') as f:
                for line in f:
                    if line.startswith('Rss:'):
                        rss += int(line.split()[1])
                    elif line.startswith('Pss:'):
                        pss += int(line.split()[1])
        except OSError:
            continue
    return rss / 1024.0, pss / 1024.0


def run_identify(record, out, jobs, extra=()):
    """Run ``identify --jobs``; return wall s, CPU s (with children), peak RSS and PSS MB."""
    load = os.getloadavg()[0]
    before = os.times()
    start = time.perf_counter()
    proc = subprocess.Popen(_command('identify', record, '--out', out, '--jobs', str(jobs),
                                     *extra),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peak = [0.0, 0.0]
    done = threading.Event()

    def sample():
        while not done.wait(SAMPLE_S):
            rss, pss = _memory([proc.pid, *children(proc.pid)])
            peak[0], peak[1] = max(peak[0], rss), max(peak[1], pss)
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    output = proc.communicate()[0]
    done.set()
    sampler.join()
    wall = time.perf_counter() - start
    after = os.times()
    if proc.returncode != 0:
        raise SystemExit(f'identify --jobs {jobs} failed ({proc.returncode}):\n{output}')
    cpu = (after.children_user - before.children_user
           + after.children_system - before.children_system)
    return {'jobs': jobs, 'wall_s': wall, 'cpu_s': cpu, 'peak_rss_mb': peak[0],
            'peak_pss_mb': peak[1], 'load': load}


def _metrics(path):
    with open(path) as f:
        doc = json.load(f)
    for m in ([doc] if 'channels' not in doc else list(doc['channels'].values())):
        for key in TIMING_KEYS:
            m.pop(key, None)
    return doc


def compare(a, b):
    """Return ``(files, differing)``: the files of tree ``a`` and those that differ in ``b``."""
    files, differing = 0, []
    for base, _, names in os.walk(a):
        for name in names:
            left = os.path.join(base, name)
            right = os.path.join(b, os.path.relpath(left, a))
            files += 1
            if not os.path.exists(right):
                differing.append(right)
            elif name == 'metrics.json':
                if _metrics(left) != _metrics(right):
                    differing.append(right)
            elif not filecmp.cmp(left, right, shallow=False):
                differing.append(right)
    for base, _, names in os.walk(b):
        for name in names:
            if not os.path.exists(os.path.join(a, os.path.relpath(os.path.join(base, name), b))):
                differing.append(os.path.join(base, name))
                files += 1
    return files, differing


def main(argv=None):
    """Make the record, run identify with each ``--jobs``, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--channels', type=int, default=468)
    parser.add_argument('--duration', type=float, default=20.0, help='record length (s)')
    parser.add_argument('--levels', type=int, default=16, help='FORC levels')
    parser.add_argument('--jobs', type=int, nargs='+',
                        default=sorted({1, len(os.sched_getaffinity(0))}))
    parser.add_argument('--rounds', type=int, default=1)
    parser.add_argument('--no-figures', action='store_true', help='identify --no-figures')
    parser.add_argument('--keep', metavar='DIR', help='work in DIR and keep it (default: a '
                        'temporary directory)')
    args = parser.parse_args(argv)
    if 1 not in args.jobs:
        parser.error('--jobs needs 1 (the reference)')
    work = args.keep or tempfile.mkdtemp(prefix='benchmark_identify_parallel_')
    os.makedirs(work, exist_ok=True)
    try:
        config = os.path.join(work, 'forc.yaml')
        write_config(config, args.channels, args.duration, args.levels)
        record = os.path.join(work, 'sim', 'run.mcap')
        if not os.path.exists(record):
            started = time.perf_counter()
            subprocess.run(_command('simulate', config, '--out', os.path.join(work, 'sim'),
                                    '--quiet'), check=True, stdout=subprocess.DEVNULL)
            print(f'record: {args.channels} channels, {args.duration:g} s FORC at 1 kHz '
                  f'({os.path.getsize(record) / 1e6:.0f} MB mcap), simulated in '
                  f'{time.perf_counter() - started:.0f} s', flush=True)
        cores = len(os.sched_getaffinity(0))
        print(f'machine: {cores} cores ({cpu_model()}), load average at the start '
              f'{os.getloadavg()[0]:.1f}\n')
        print('| round | --jobs | wall (s) | CPU (s) | CPU / wall (cores) | peak RSS, tree (MB) '
              '| peak PSS, tree (MB) | load average |')
        print('|---:|---:|---:|---:|---:|---:|---:|---:|')
        rows, out = [], os.path.join(work, 'out')
        for k in range(args.rounds):
            for jobs in (args.jobs if k % 2 == 0 else args.jobs[::-1]):
                shutil.rmtree(out, ignore_errors=True)
                row = run_identify(record, out, jobs,
                                   ['--no-figures'] if args.no_figures else [])
                row['round'] = k
                kept = os.path.join(work, f'out_jobs{jobs}_round{k}')
                shutil.rmtree(kept, ignore_errors=True)
                os.rename(out, kept)
                row['dir'] = kept
                rows.append(row)
                print(f'| {k} | {jobs} | {row["wall_s"]:.1f} | {row["cpu_s"]:.1f} | '
                      f'{row["cpu_s"] / row["wall_s"]:.2f} | {row["peak_rss_mb"]:.0f} | '
                      f'{row["peak_pss_mb"]:.0f} | {row["load"]:.1f} |', flush=True)
        reference = [r for r in rows if r['jobs'] == 1]
        print()
        for jobs in args.jobs:
            mine = [r for r in rows if r['jobs'] == jobs]
            ratio = statistics.median(m['wall_s'] / r['wall_s'] for m, r in zip(mine, reference))
            files, differing = 0, []
            for m, r in zip(mine, reference):
                n, d = compare(r['dir'], m['dir'])
                files, differing = files + n, differing + d
            print(f'--jobs {jobs}: time / --jobs 1 {ratio:.2f} (median of {len(mine)}), peak '
                  f'memory {max(m["peak_rss_mb"] for m in mine) / 1024:.2f} GB RSS, '
                  f'{max(m["peak_pss_mb"] for m in mine) / 1024:.2f} GB PSS; files: '
                  + ('identical to --jobs 1' if not differing else
                     f'{len(differing)} of {files} differ, e.g. {differing[0]}')
                  + f' ({files} compared)')
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    raise SystemExit(main())
