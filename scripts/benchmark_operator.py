#!/usr/bin/env python3
"""
Benchmark the Preisach operator: steps per second against a brute-force relay update.

Two inputs: a fixed 0.1-10 Hz chirp sampled at 10 kHz (each step moves the input
by at most a few cells) and a walk of +-1.5 cells per step reflected inside
[-0.95, 0.95] (every step crosses at least one cell edge and relay threshold).
The brute force updates every hysteron with numpy per step, as the paper's
(beta, alpha)-matrix implementation does (the relay sum of ``test/helpers/independent.py``,
the tests' oracle, one relay a cell).  The operator is timed as
``model.run(u_array)`` (one compiled call) and as a Python loop of
``model.step(u)`` (the cost of one call from Python).
"""

import argparse
import math
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))

from helpers import independent  # noqa: E402
from preisach_ff.core import density  # noqa: E402
from preisach_ff.core.preisach import PreisachModel  # noqa: E402


def chirp_input(seconds, rate=10000.0):
    """Return the 0.9-amplitude 0.1-10 Hz chirp over ``seconds`` (rate samples/s)."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    return 0.9 * np.sin(2 * math.pi * (0.1 * t + 9.9 * t * t / (2 * seconds)))


def crossing_input(steps, n, seed=0):
    """Return a walk of +-1.5 cells per step, reflected inside [-0.95, 0.95]."""
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], steps)
    u = np.empty(steps)
    x = 0.0
    for k, sign in enumerate(signs):
        x += sign * 3.0 / n
        x = 1.9 - x if x > 0.95 else -1.9 - x if x < -0.95 else x
        u[k] = x
    return u


def brute_force_rate(weights, u, repeat):
    """Return the best steps/s of a numpy update of every relay over ``repeat`` runs."""
    relays = independent.cell_relays(weights, 1)     # one relay a cell, at its centre
    best = 0.0
    for _ in range(repeat):
        start = time.perf_counter()
        independent.relay_sum(relays, u)
        best = max(best, len(u) / (time.perf_counter() - start))
    return best


def operator_rate(weights, mode, u, repeat, loop=False):
    """Return the best steps/s of ``PreisachModel.run`` (or a ``step`` loop) over ``repeat``."""
    best = 0.0
    for _ in range(repeat):
        model = PreisachModel(weights, mode=mode)
        step = model.step
        start = time.perf_counter()
        if loop:
            for x in u.tolist():
                step(x)
        else:
            model.run(u)
        best = max(best, len(u) / (time.perf_counter() - start))
    return best


def main(argv=None):
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--meshes', type=int, nargs='+', default=[50, 400, 800])
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='chirp length in seconds at 10 kHz (default 10: 100000 steps)')
    parser.add_argument('--brute-steps', type=int, default=1000,
                        help='steps timed for the brute force (default 1000)')
    parser.add_argument('--repeat', type=int, default=3, help='best of this many runs')
    args = parser.parse_args(argv)
    chirp = chirp_input(args.seconds)
    print('| input | mesh n | mode | run steps/s | run / brute | step() loop steps/s '
          '| step / brute | brute force steps/s |')
    print('|---|---:|---|---:|---:|---:|---:|---:|')
    for n in args.meshes:
        weights = density.gaussian(n, (0.2, -0.2), [[0.15, 0.05], [0.05, 0.15]])
        for name, u in (('chirp', chirp), ('cell-crossing', crossing_input(chirp.size, n))):
            brute = brute_force_rate(weights, u[:args.brute_steps], args.repeat)
            for mode in ('discrete', 'continuous'):
                run = operator_rate(weights, mode, u, args.repeat)
                loop = operator_rate(weights, mode, u, args.repeat, loop=True)
                print(f'| {name} | {n} | {mode} | {run:,.0f} | {run / brute:,.0f}x '
                      f'| {loop:,.0f} | {loop / brute:,.0f}x | {brute:,.0f} |', flush=True)


if __name__ == '__main__':
    main()
