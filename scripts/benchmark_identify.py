"""
Benchmark of ``preisach-ff identify``: fit time and accuracy on plants off the built-ins.

Six parts.  (1) Plants whose density is neither uniform nor a single Gaussian
(a mixture of two Gaussians and a reversible part on the diagonal), on mesh 80,
continuous, with output noise of std 1e-3: a 20 s excitation at 1 kHz
(``--signal``) identified with the default options (``default``: mesh and
penalties chosen on the held-out end) and on meshes M; printed per fit: the
wall time, the held-out open-loop max |y_model - y_plant| on the 10 s paper
chirp (0.1-10 Hz, amplitude 0.9, both from negative saturation, noise-free),
and the closed-loop max |r - y| per chirp band with the identified, the true and
a uniform compensator model (implicit method, K = 6000).  (2) A synthetic
nearly-linear magnet (``synthetic.magnet``: 95 % reversible, a thin loop, six
quasi-static runs of about 190 setpoints, noise 1e-4 of the output range),
default options with ``--holdout 0.107``: held-out RMS and max against the
straight line's.  (3) The default search on a 60 s 1 kHz record and on the
magnet's setpoints through the ``preisach-ff identify`` command (a CSV), wall
time and peak memory of that process.  (4) The non-negative least squares of
one search step (mesh 30, continuous, the 20 s excitation of part 1, a penalty
of the grid): :func:`~preisach_ff.core.identification.nnls_gram` cold and
warm-started from the neighbouring penalty's free set, against
``scipy.optimize.nnls`` on the Cholesky factor of the same normal equations.
(5) Identification with a prior from an ordinary compensated run (issue 21's
target): a 10 s chirp (0.1-10 Hz, amplitude 0.9) tracked by the implicit
compensator (K = 6000) with the prior's model (mesh 40, continuous) on a plant
(continuous, noise 1e-3) of the true density (``synthetic.plant_density`` resampled
onto mesh 40, so that the true model is a model of the prior's mesh),
offline; the held-out RMS of the prior and of the result, for the true model,
another density and the uniform one as prior; then the refit time of a 20 s window at 1
kHz (mesh 40, the running model as prior), cold and warm-started from the fit
of the window 5 s earlier.
(6) The sparse campaign (``synthetic.campaign``, ``--family`` of ``synthetic.FAMILIES``,
seeds ``--first-campaign`` on, ``--campaigns`` of them), its last two runs held
out, default options: the chosen candidate's held-out RMS against the oracle's
(every candidate of the search fitted to the fitted runs and scored on the
held-out ones), against the best candidate's error on fresh runs of the
noise-free plant, and the straight line's.  The plants are
:mod:`preisach_ff.experiment.synthetic`'s.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import campaigns
from preisach_ff.core import density, identification, metrics, signals
from preisach_ff.core.compensator import Compensator
from preisach_ff.core.plant import Plant
from preisach_ff.core.preisach import PreisachModel
from preisach_ff.experiment.synthetic import (campaign, FAMILIES, magnet, MAGNET_NOISE,
                                              plant_density)


def closed_loop(model, plant_weights, chirp, t, gain):
    """Return ``(r, y)`` of the implicit compensator with ``model`` on the true plant."""
    comp = Compensator(model, gain, method='implicit')
    plant = Plant(PreisachModel(plant_weights, mode='continuous'))
    r = chirp(t)
    y = np.empty_like(r)
    for k, (tk, rk) in enumerate(zip(t.tolist(), r.tolist())):
        y[k] = plant.step(tk, comp.update(tk, rk))
    return r, y


def synthetic(args):
    """Print part (1): today's synthetic plants, default options and given meshes."""
    rate, duration = 1000.0, 20.0
    t = np.arange(int(duration * rate) + 1) / rate
    if args.signal == 'forc':
        excitation = signals.Forc(16, amplitude=1.0, duration=duration)
    else:
        excitation = signals.Excitation(200, amplitude=1.0, seed=1, duration=duration)
    chirp = signals.Chirp()
    t_chirp = np.arange(10001) / rate
    freq = chirp.frequency(t_chirp)
    rng = np.random.default_rng(0)
    print('| plant | M | fit wall time (s) | open-loop max abs(y_model - y_plant) | model '
          '| closed-loop max abs(r - y) per band 0.1-0.2 / 0.2-0.5 / 0.5-1 / 1-2 / 2-5 / '
          '5-10 Hz |')
    print('|---|---:|---:|---:|---|---|')
    for variant in range(args.plants):
        true_w = plant_density(80, variant)
        plant = PreisachModel(true_w, mode='continuous')
        u = excitation(t)
        y = plant.run(u) + rng.normal(0.0, args.noise, len(u))
        plant.reset()
        y_chirp = plant.run(chirp(t_chirp))
        rows = {}
        for label, w in (('true', true_w), ('uniform', density.uniform(80))):
            r, yc = closed_loop(PreisachModel(w, mode='continuous'), true_w, chirp, t_chirp,
                                args.gain)
            rows[label] = metrics.compute(t_chirp, r, r, yc, frequency=freq)
        for mesh in args.meshes:
            start = time.perf_counter()
            fit = identification.identify(u, y, mesh=None if mesh == 'default' else int(mesh))
            wall = time.perf_counter() - start
            model = fit.preisach_model()
            open_loop = float(np.max(np.abs(model.run(chirp(t_chirp)) - y_chirp)))
            model.reset()
            r, yc = closed_loop(model, true_w, chirp, t_chirp, args.gain)
            found = metrics.compute(t_chirp, r, r, yc, frequency=freq)
            label = f'default ({fit.mesh})' if mesh == 'default' else mesh
            for name, m in (('identified', found), ('true', rows['true']),
                            ('uniform', rows['uniform'])):
                bands = ' / '.join('-' if v is None else f'{v:.1e}'
                                   for v in m['band_max_abs_error'])
                head = (f'| {variant} | {label} | {wall:.1f} | {open_loop:.2e} '
                        if name == 'identified' else '| | | | ')
                print(f'{head}| {name} | {bands} |', flush=True)


def nearly_linear(args):
    """Print part (2): the synthetic magnet, default options, ``--holdout 0.107``."""
    print('\n| magnet seed | mesh | reversible (share) | held-out RMS | held-out max | '
          'straight line RMS | line / model | noise std | fit wall time (s) |')
    print('|---:|---:|---|---:|---:|---:|---:|---:|---:|')
    for seed in range(args.magnets):
        _, u, y = magnet(seed)
        start = time.perf_counter()
        fit = identification.identify(u, y, holdout=0.107)
        wall = time.perf_counter() - start
        m = fit.metrics
        print(f'| {seed} | {fit.mesh} | {m["reversible"]} ({m["reversible_share"]:.3f}) | '
              f'{m["validation_rms"]:.2e} | {m["validation_max_abs"]:.2e} | '
              f'{m["baseline_rms"]:.2e} | {m["baseline_rms"] / m["validation_rms"]:.0f}x | '
              f'{MAGNET_NOISE:.0e} | {wall:.2f} |', flush=True)


def sparse_campaign(args):
    """
    Print part (6): the campaigns, their last two runs held out, against the oracle.

    Per seed the chosen candidate's held-out RMS and the oracle's (every
    candidate of the search fitted to the fitted runs and scored on the held-out
    ones); ``one run chooses`` is what a choice by the true error on one of the
    two held-out runs scores on the other, over the oracle of that run (the
    larger of the two ways): how far the best candidate on unseen runs depends
    on which runs they are; ``true error`` the chosen candidate's RMS against
    the noise-free plant on 20 fresh runs of the same kind (another seed's), over
    the best candidate's there.  Then the distributions of the ratios.
    """
    print(f'\n| {args.family} campaign seed | samples | folds | chosen (mesh, penalty, R) | '
          'held-out RMS | oracle best | chosen / oracle | one run chooses | true error: '
          'chosen / best | line / chosen | fit wall / CPU time (s) |')
    print('|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|')
    ratios, crossed, truths = [], [], []
    for seed in range(args.first_campaign, args.first_campaign + args.campaigns):
        _, u, y, firsts, fresh, truth, holdout = campaigns.held_out(seed, args.family)
        t0, c0 = time.perf_counter(), time.process_time()
        fit = identification.identify(u, y, holdout=holdout)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        m = fit.metrics
        oracle, true_error, chosen_true = [], [], None
        # each candidate fitted to the fitted runs, scored on the end
        for c, held, e in campaigns.refitted(fit, u, y, fresh, truth):
            rev = None if c['reversible'] == 'linear' else c['reversible']
            oracle.append(held)
            true_error.append(float(np.sqrt(np.mean(e * e))))
            if (c['mesh'], c['regularization_relative'], rev) == (
                    fit.mesh, m['regularization_relative'],
                    m['reversible_regularization_relative']):
                chosen_true = true_error[-1]
        runs = [slice(0, firsts[-1] - fit.split), slice(firsts[-1] - fit.split, None)]
        per_run = np.array([[np.sqrt(np.mean(e[r] ** 2)) for r in runs] for e in oracle])
        cross = max(per_run[np.argmin(per_run[:, a]), b] / per_run[:, b].min()
                    for a, b in ((0, 1), (1, 0)))
        best = min(float(np.sqrt(np.mean(e * e))) for e in oracle)
        ratios.append(m['validation_rms'] / best)
        crossed.append(cross)
        truths.append(chosen_true / min(true_error))
        rev = m['reversible'] if m['reversible'] == 'linear' else \
            f'piecewise {m["reversible_regularization_relative"]:g}'
        print(f'| {seed} | {len(u)} | {m["selection"]} | {fit.mesh}, '
              f'{m["regularization_relative"]:g}, {rev} | {m["validation_rms"]:.2e} | '
              f'{best:.2e} | {ratios[-1]:.2f} | {cross:.2f} | {truths[-1]:.2f} | '
              f'{m["baseline_rms"] / m["validation_rms"]:.0f}x | {wall:.1f} / {cpu:.1f} |',
              flush=True)
    for label, r in (('chosen / oracle', np.array(ratios)),
                     ('one run chooses', np.array(crossed)),
                     ('true error, chosen / best', np.array(truths))):
        print(f'\n{label} over {len(r)} seeds: mean {r.mean():.2f}, median {np.median(r):.2f}, '
              f'90th percentile '
              f'{np.percentile(r, 90):.2f}, max {r.max():.2f}; at most 1.2 on '
              f'{int(np.sum(r <= 1.2))} of {len(r)}')


def _command(csv, out, extra=()):
    """
    Run ``preisach-ff identify`` on ``csv``; return (wall s, CPU s, peak RSS MB, stdout).

    Through ``/usr/bin/time``: a child's peak memory is counted from its own fork,
    not from this large process (Linux keeps ``ru_maxrss`` across ``exec``).
    """
    with tempfile.NamedTemporaryFile('r') as peak:
        start = time.perf_counter()
        done = subprocess.run(['/usr/bin/time', '-f', '%U %S %M', '-o', peak.name,
                               sys.executable,
                               '-m', 'preisach_ff.app.cli', 'identify', csv, '--out', out,
                               '--no-figures', *extra], capture_output=True, text=True,
                              check=True)
        wall = time.perf_counter() - start
        user, system, rss = peak.read().split()[-3:]
        return wall, float(user) + float(system), int(rss) / 1024.0, done.stdout


def search_cost(args):
    """Print part (3): the default search through the command, wall time and memory."""
    print('\n| record | samples | chosen mesh | held-out RMS | wall time (s) | CPU time (s) | '
          'peak memory (MB) |')
    print('|---|---:|---:|---:|---:|---:|---:|')
    with tempfile.TemporaryDirectory() as tmp:
        rate, duration = 1000.0, 60.0
        t = np.arange(int(duration * rate) + 1) / rate
        u = signals.Excitation(600, amplitude=1.0, seed=3, duration=duration)(t)
        plant = PreisachModel(density.load(os.path.join(os.path.dirname(__file__), '..',
                                                        'config', 'identify_plant.npy')),
                              mode='continuous')
        y = plant.run(u) + np.random.default_rng(1).normal(0.0, 1e-3, len(u))
        _, um, ym = magnet()
        for label, (uu, yy), extra in (
                ('magnet, 190 quasi-static setpoints', (um, ym), ('--holdout', '0.107')),
                ('60 s at 1 kHz, excitation, config/identify_plant.npy', (u, y), ())):
            csv = os.path.join(tmp, 'rec.csv')
            np.savetxt(csv, np.column_stack([uu, yy]), delimiter=',', header='u,y',
                       comments='')
            wall, cpu, peak, out = _command(csv, os.path.join(tmp, 'out'), extra)
            m = json.load(open(os.path.join(tmp, 'out', 'metrics.json')))
            print(f'| {label} | {len(uu)} | {m["mesh"]} | {m["validation_rms"]:.2e} | '
                  f'{wall:.1f} | {cpu:.1f} | {peak:.0f} |', flush=True)


def nnls_cost(args):
    """Print part (4): one penalized NNLS of the search, ours cold and warm vs scipy's."""
    from scipy import linalg, optimize
    from threadpoolctl import threadpool_limits
    from preisach_ff.core.identification import nnls, problem, reversible_columns, rows
    rate, duration, mesh = 1000.0, 20.0, 30
    t = np.arange(int(duration * rate) + 1) / rate
    u = signals.Excitation(200, amplitude=1.0, seed=1, duration=duration)(t)
    y = PreisachModel(plant_density(80), mode='continuous').run(u) + \
        np.random.default_rng(0).normal(0.0, args.noise, len(u))
    x = np.clip(u, -1.0, 1.0)
    blocks = [(0, len(u))]
    prob = problem.Problem(rows.design(x, mesh), reversible_columns(x, mesh), y, blocks,
                           None)

    def best_of(f, repeat=5):
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            out = f()
            times.append(time.perf_counter() - start)
        return min(times), out

    print('\n| solver (mesh 30, 20 s at 1 kHz, one penalty) | unknowns | wall time (ms) | '
          'max abs difference to scipy |')
    print('|---|---:|---:|---:|')
    with threadpool_limits(limits=1, user_api='blas'):
        for rel, near in ((1e-3, 1e-2), (1e-5, 1e-4)):
            A, b, _, _ = prob.system([0], rel, 1e-2)
            _, (_, warm_set) = best_of(lambda: nnls.nnls_gram(
                *prob.system([0], near, 1e-2)[:2]), 1)
            cold_t, (cold, _) = best_of(lambda: nnls.nnls_gram(A, b))
            warm_t, (warm, _) = best_of(lambda: nnls.nnls_gram(A, b, warm_set))

            def scipy_nnls():
                R = linalg.cholesky(A, lower=False)
                c = linalg.solve_triangular(R, b, trans='T')
                return optimize.nnls(R, c, maxiter=50 * len(b))[0]
            ref_t, ref = best_of(scipy_nnls)
            for label, wall, sol in ((f'nnls_gram, cold, penalty {rel:g}', cold_t, cold),
                                     (f'nnls_gram, warm from {near:g}', warm_t, warm),
                                     ('scipy.optimize.nnls on the Cholesky factor', ref_t,
                                      ref)):
                print(f'| {label} | {len(b)} | {1e3 * wall:.1f} | '
                      f'{np.max(np.abs(sol - ref)):.1e} |', flush=True)


def write_campaign(directory, seed=0):
    """Write the campaign as ``run<k>.csv`` (u,y) and ``campaign.csv`` (run,u,y); print it."""
    _, u, y, firsts = campaign(seed)
    os.makedirs(directory, exist_ok=True)
    edges = list(firsts) + [len(u)]
    runs = np.zeros(len(u), dtype=int)
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        runs[lo:hi] = k
        np.savetxt(os.path.join(directory, f'run{k}.csv'), np.c_[u[lo:hi], y[lo:hi]],
                   delimiter=',', header='u,y', comments='')
    np.savetxt(os.path.join(directory, 'campaign.csv'), np.c_[runs, u, y], delimiter=',',
               header='run,u,y', comments='', fmt=('%d', '%.17g', '%.17g'))
    start = identification.memory_start(u)
    print(f'{directory}: {len(firsts)} runs, {len(u)} setpoints; the last two runs are '
          f'--holdout {(len(u) - firsts[-2]) / (len(u) - start):.4f}')


def _compensated(prior_weights, plant_weights, duration, seed=0):
    """Return ``(u, y)`` of a chirp tracked with the prior's model on the plant (offline)."""
    from preisach_ff.experiment import schema, simulation
    model = {'mode': 'continuous', 'input_range': [-1.0, 1.0], 'output_range': [-1.0, 1.0],
             'channels': ['actuator']}
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for name, w in (('prior', prior_weights), ('plant', plant_weights)):
            paths.append(os.path.join(tmp, f'{name}.npy'))
            np.save(paths[-1], w)
        params = {
            'compensator': schema.validate('compensator', dict(
                model, density=paths[0], mesh=len(prior_weights), gain=6000.0,
                method='implicit')),
            'plant_simulator': schema.validate('plant_simulator', dict(
                model, density=paths[1], mesh=len(plant_weights), noise_std=1e-3,
                seed=seed)),
            'reference_generator': schema.validate('reference_generator', {
                'channels': ['actuator'], 'signal': 'chirp', 'amplitude': 0.9,
                'duration': float(duration), 'rate': 1000.0, 'f1': 10.0}),
        }
        run = simulation.simulate(params)
    return run.u[:, 0], run.y[:, 0]


def prior_target(args):
    """Print part (5): identification with --prior from a compensated chirp, refit time."""
    mesh = 40
    truth = density.resample(plant_density(80), mesh)
    print('\n| prior (mesh 40) | held-out RMS of the prior | held-out RMS of the result | '
          'kept the prior | informed share | penalty | wall time (s) | CPU time (s) |')
    print('|---|---:|---:|---|---:|---:|---:|---:|')
    for label, weights in (('the true model', truth),
                           ('another density (plant variant 1)', plant_density(mesh, 1)),
                           ('uniform', density.uniform(mesh))):
        prior = identification.Prior(weights, None, mesh, 'continuous', (-1.0, 1.0),
                                     (-1.0, 1.0))
        u, y = _compensated(weights, truth, 10.0)
        identification.identify(u, y, prior=prior)       # imports, compiled code
        start, start_cpu = time.perf_counter(), time.process_time()
        fit = identification.identify(u, y, prior=prior)
        wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
        m = fit.metrics
        print(f'| {label} | {m["prior_validation_rms"]:.4e} | {m["validation_rms"]:.4e} | '
              f'{"yes" if m["kept_prior"] else "no"} (fit {m["candidate_validation_rms"]:.4e})'
              f' | {m["informed_share"]:.2f} | {m["regularization_relative"]:g} | '
              f'{wall:.2f} | {cpu:.2f} |', flush=True)
    prior = identification.Prior(plant_density(mesh, 1), None, mesh, 'continuous',
                                 (-1.0, 1.0), (-1.0, 1.0))
    u, y = _compensated(prior.weights, truth, 25.0)
    window = 20000
    print('\n| refit of a 20 s window at 1 kHz, mesh 40, toward the running model '
          '| candidates | wall time (s), best of 3 | CPU time (s), best of 3 |')
    print('|---|---:|---:|---:|')
    previous = identification.identify(u[:window], y[:window], prior=prior)
    for label, warm in (('cold', None), ('warm-started from the window 5 s earlier',
                                         previous)):
        times, cpu = [], []
        for _ in range(3):
            start, start_cpu = time.perf_counter(), time.process_time()
            fit = identification.identify(u[5000:5000 + window], y[5000:5000 + window],
                                          prior=prior, warm_start=warm)
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        print(f'| {label} | {len(fit.metrics["search"])} | {min(times):.2f} | '
              f'{min(cpu):.2f} |', flush=True)


def main(argv=None):
    """Run the benchmark and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--meshes', nargs='+', default=['default', 40, 80],
                        help='meshes of part (1): default (searched) or M')
    parser.add_argument('--plants', type=int, default=1, help='plant variants (default 1)')
    parser.add_argument('--magnets', type=int, default=3, help='magnet noise seeds (default 3)')
    parser.add_argument('--campaigns', type=int, default=8,
                        help='campaign seeds of part 6 (default 8)')
    parser.add_argument('--first-campaign', type=int, default=0,
                        help='first campaign seed of part 6 (default 0)')
    parser.add_argument('--family', choices=sorted(FAMILIES), default='magnet',
                        help='plant family of part 6\'s campaigns (default magnet)')
    parser.add_argument('--signal', choices=('excitation', 'forc'), default='excitation')
    parser.add_argument('--noise', type=float, default=1e-3)
    parser.add_argument('--gain', type=float, default=6000.0)
    parser.add_argument('--parts', type=int, nargs='+', default=[1, 2, 3],
                        choices=(1, 2, 3, 4, 5, 6))
    parser.add_argument('--write-campaign', metavar='DIR',
                        help='write the campaign (seed 0) as CSV files to DIR and stop')
    args = parser.parse_args(argv)
    if args.write_campaign:
        return write_campaign(args.write_campaign)
    for part, run in ((1, synthetic), (2, nearly_linear), (3, search_cost), (4, nnls_cost),
                      (5, prior_target), (6, sparse_campaign)):
        if part in args.parts:
            run(args)


if __name__ == '__main__':
    main()
