#!/usr/bin/env python3
"""
Benchmark the offline closed loop: wall time and real-time factor of the 10 s chirp.

One channel, the paper's mesh (n = 400) and K = 6000, for the explicit method
(h = 10 us, 100 internal steps per 1 kHz sample) and the implicit method at the
1 kHz reference rate, both densities and both evaluation modes.
"""

import argparse

from preisach_ff.experiment import params_file, simulation


def main(argv=None):
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--mesh', type=int, default=400)
    parser.add_argument('--repeat', type=int, default=2, help='best of this many runs')
    args = parser.parse_args(argv)
    print('| density | mode | method | wall time (s) | real-time factor | max abs(r - y) |')
    print('|---|---|---|---:|---:|---:|')
    for name in ('uniform', 'gaussian'):
        params = params_file.load_config(params_file.packaged_config(f'paper_{name}_chirp.yaml'))
        for mode in ('discrete', 'continuous'):
            for method in ('implicit', 'explicit'):
                run_params = simulation.apply_overrides(params, mode=mode, method=method,
                                                        mesh=args.mesh)
                runs = [simulation.simulate(run_params) for _ in range(args.repeat)]
                best = min(runs, key=lambda r: r.wall_time_s)
                duration = best.t[-1] - best.t[0]
                print(f'| {name} | {mode} | {method} | {best.wall_time_s:.3f} '
                      f'| {duration / best.wall_time_s:.1f}x '
                      f'| {best.metrics()["max_abs_error"]:.2e} |')


if __name__ == '__main__':
    main()
