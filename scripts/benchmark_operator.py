#!/usr/bin/env python3
"""
Benchmark the Preisach operator: steps per second against a brute-force relay update.

The input is a fixed 0.1-10 Hz chirp sampled at 10 kHz (so each step moves the
input by at most a few cells).  The brute force updates every hysteron with numpy
per step, as the paper's (beta, alpha)-matrix implementation does.
"""

import argparse
import math
import time

import numpy as np
from preisach_ff.core import density
from preisach_ff.core.preisach import PreisachModel


def chirp_input(seconds, rate=10000.0):
    """Return the 0.9-amplitude 0.1-10 Hz chirp over ``seconds`` (rate samples/s)."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    return 0.9 * np.sin(2 * math.pi * (0.1 * t + 9.9 * t * t / (2 * seconds)))


def brute_force_rate(weights, u):
    """Return steps/s of a numpy update of every relay (up at u >= alpha, down at u <= beta)."""
    n = weights.shape[0]
    c = density.centers(n)
    alpha, beta = np.meshgrid(c, c, indexing='ij')
    lower = alpha >= beta
    w, a, b = weights[lower], alpha[lower], beta[lower]
    state = -np.ones(w.shape)
    start = time.perf_counter()
    for x in u:
        state = np.where(x >= a, 1.0, np.where(x <= b, -1.0, state))
        float(w @ state)
    return len(u) / (time.perf_counter() - start)


def operator_rate(weights, mode, u, repeat):
    """Return the best steps/s of ``PreisachModel.run`` over ``repeat`` runs."""
    best = 0.0
    for _ in range(repeat):
        model = PreisachModel(weights, mode=mode)
        start = time.perf_counter()
        model.run(u)
        best = max(best, len(u) / (time.perf_counter() - start))
    return best


def main(argv=None):
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--meshes', type=int, nargs='+', default=[50, 100, 200, 400, 800])
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='chirp length in seconds at 10 kHz (default 10: 100000 steps)')
    parser.add_argument('--brute-steps', type=int, default=2000,
                        help='steps timed for the brute force (default 2000)')
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args(argv)
    u = chirp_input(args.seconds)
    print('| mesh n | hysterons | discrete steps/s | continuous steps/s | brute force steps/s '
          '| discrete / brute |')
    print('|---:|---:|---:|---:|---:|---:|')
    rates = []
    for n in args.meshes:
        weights = density.uniform(n)
        disc = operator_rate(weights, 'discrete', u, args.repeat)
        cont = operator_rate(weights, 'continuous', u, args.repeat)
        brute = brute_force_rate(weights, u[:args.brute_steps])
        rates += [disc, cont]
        print(f'| {n} | {n * (n + 1) // 2} | {disc:,.0f} | {cont:,.0f} | {brute:,.0f} '
              f'| {disc / brute:,.0f}x |')
    print(f'\nthroughput spread over meshes {args.meshes}: max/min = '
          f'{max(rates[0::2]) / min(rates[0::2]):.2f} (discrete), '
          f'{max(rates[1::2]) / min(rates[1::2]):.2f} (continuous)')


if __name__ == '__main__':
    main()
