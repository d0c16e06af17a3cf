#!/usr/bin/env python3
"""
Benchmark the compensator bank: time per 1 kHz sample and memory per channel, N channels.

For each channel count N, method (implicit; explicit with h = 10 us, 100
internal steps per sample) and density layout (one density shared by every
channel, or a Gaussian density of its own per channel, each with another mean),
a fresh process builds the bank from parameters (``build.build_bank``, n = 400
continuous by default) and times ``CompensatorBank.update_array`` over
``--samples`` samples of a 5 Hz sine (a phase per channel) at 1 kHz.  Reported:
build time, p50/p99/max wall time per sample, the p99 of its CPU time (the
thread's, so without the preemptions of a busy machine), the resident memory per added channel (RSS
growth from building the N-channel bank, over N, in a process that holds
one-channel banks of the shared density already) and the bytes of the channel
state arrays (memory stack, present input/output, integrator, settings) per
channel.
Prints a markdown table.

Example::

    .venv/bin/python scripts/benchmark_bank.py --channels 1 10 100 1000
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def rss_mb():
    """Resident set size of this process (MB)."""
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE') / 2 ** 20


def measure(channels, method, layout, mesh, samples, mode):
    """Build one bank and time it; return a dict of results (run in a fresh process)."""
    from preisach_ff.core import kernels  # noqa: F401  (numba and the kernels loaded first)
    from preisach_ff.experiment import build, schema

    names = [f'c{k}' for k in range(channels)]
    values = {'channels': names, 'mesh': mesh, 'mode': mode, 'density': 'gaussian',
              'method': method, 'max_step': 1e-5, 'gain': 6000.0}
    if layout == 'per-channel':
        for k, name in enumerate(names):
            values[f'{name}.density_mean'] = [0.2 + 0.1 * k / channels, -0.2]
    # One-channel banks of the shared density first (kept, so that first-build effects
    # are paid): the memory measured below is what N more channels add (with
    # per-channel densities: their tables too).
    shared = dict({k: v for k, v in values.items() if '.' not in k}, channels=['w'])
    warm = [build.build_bank(schema.validate('compensator', shared)) for _ in range(2)]
    warm[0].update_array(0.0, [0.0])
    warm[0].update_array(1e-3, [0.1])
    before = rss_mb()
    start = time.perf_counter()
    bank = build.build_bank(schema.validate('compensator', values))
    build_s = time.perf_counter() - start
    grown = rss_mb() - before
    state = sum(a.nbytes for a in bank.kernel_arrays()[1:])   # all but the Everett tables
    phase = np.linspace(0.0, 2 * np.pi, channels, endpoint=False)
    times, cpu = np.empty(samples), np.empty(samples)
    for k in range(samples):
        t = k * 1e-3
        r = 0.8 * np.sin(2 * np.pi * 5.0 * t + phase)
        start, start_cpu = time.perf_counter(), time.thread_time()
        bank.update_array(t, r)
        times[k], cpu[k] = time.perf_counter() - start, time.thread_time() - start_cpu
    times, cpu = times[1:] * 1e3, cpu[1:] * 1e3   # the first sample only sets the time base
    return {'channels': channels, 'method': method, 'layout': layout, 'build_s': build_s,
            'p50': float(np.percentile(times, 50)), 'p99': float(np.percentile(times, 99)),
            'max': float(times.max()), 'cpu_p99': float(np.percentile(cpu, 99)),
            'mb_per_channel': grown / channels,
            'state_kb': state / channels / 1024}


def main(argv=None):
    """Run every configuration in its own process and print the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--channels', type=int, nargs='+', default=[1, 10, 100, 1000])
    p.add_argument('--methods', nargs='+', default=['implicit', 'explicit'],
                   choices=['implicit', 'explicit', 'inverse'])
    p.add_argument('--layouts', nargs='+', default=['shared', 'per-channel'],
                   choices=['shared', 'per-channel'])
    p.add_argument('--mesh', type=int, default=400)
    p.add_argument('--mode', default='continuous', choices=['continuous', 'discrete'])
    p.add_argument('--samples', type=int, default=2000,
                   help='samples timed per configuration (default 2000)')
    p.add_argument('--one', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(measure(**json.loads(args.one))))
        return 0
    print(f'n = {args.mesh}, {args.mode}, K = 6000, 1 kHz samples, {os.cpu_count()} CPUs\n')
    print('| channels | method | density | build (s) | per sample p50 / p99 / max (ms) '
          '| CPU time p99 (ms) | RSS per added channel (MB) | state arrays per channel (KB) |')
    print('|---:|---|---|---:|---|---:|---:|---:|')
    for layout in args.layouts:
        for method in args.methods:
            for channels in args.channels:
                one = dict(channels=channels, method=method, layout=layout, mesh=args.mesh,
                           samples=args.samples, mode=args.mode)
                proc = subprocess.run([sys.executable, __file__, '--one', json.dumps(one)],
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    print(f'| {channels} | {method} | {layout} | failed: '
                          f'{proc.stderr.strip().splitlines()[-1]} | | | | |', flush=True)
                    continue
                r = json.loads(proc.stdout.splitlines()[-1])
                print(f'| {channels} | {method} | {layout} | {r["build_s"]:.2f} '
                      f'| {r["p50"]:.3f} / {r["p99"]:.3f} / {r["max"]:.2f} '
                      f'| {r["cpu_p99"]:.3f} | {r["mb_per_channel"]:.3f} '
                      f'| {r["state_kb"]:.1f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
