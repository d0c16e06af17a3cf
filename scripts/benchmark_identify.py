"""
Benchmark of ``preisach-ff identify``: fit time and accuracy on plants off the built-ins.

Each plant has a density that is neither uniform nor a single Gaussian (a mixture
of two Gaussians and a reversible part on the diagonal), on mesh 80, continuous,
with output noise of std 1e-3.  A 20 s excitation at 1 kHz (``--signal``) is
identified on meshes M in {20, 40, 80}; printed per M: the fit wall time, the
held-out open-loop max |y_model - y_plant| on the 10 s paper chirp (0.1-10 Hz,
amplitude 0.9, both from negative saturation, noise-free), and the closed-loop
max |r - y| per chirp band with the identified, the true and a uniform
compensator model (implicit method, K = 6000).
"""

import argparse
import time

import numpy as np

from preisach_ff.core import density, identification, metrics, signals
from preisach_ff.core.compensator import Compensator
from preisach_ff.core.plant import Plant
from preisach_ff.core.preisach import PreisachModel


def plant_density(n, variant=0):
    """Return a two-Gaussian mixture plus a reversible diagonal part on mesh ``n``."""
    shift = 0.15 * variant
    w = (0.6 * density.gaussian(n, (0.3 - shift, -0.3), ((0.05, 0.02), (0.02, 0.05)))
         + 0.25 * density.gaussian(n, (-0.2, -0.5 + shift), ((0.03, 0.0), (0.0, 0.03))))
    c = density.centers(n)
    diag = np.exp(-c * c / 0.3)
    w = w + 0.15 * np.diag(diag / diag.sum())
    return density.validate(w)


def closed_loop(model, plant_weights, chirp, t, gain):
    """Return ``(r, y)`` of the implicit compensator with ``model`` on the true plant."""
    comp = Compensator(model, gain, method='implicit')
    plant = Plant(PreisachModel(plant_weights, mode='continuous'))
    r = chirp(t)
    y = np.empty_like(r)
    for k, (tk, rk) in enumerate(zip(t.tolist(), r.tolist())):
        y[k] = plant.step(tk, comp.update(tk, rk))
    return r, y


def main(argv=None):
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--meshes', type=int, nargs='+', default=[20, 40, 80])
    parser.add_argument('--plants', type=int, default=1, help='plant variants (default 1)')
    parser.add_argument('--signal', choices=('excitation', 'forc'), default='excitation')
    parser.add_argument('--noise', type=float, default=1e-3)
    parser.add_argument('--gain', type=float, default=6000.0)
    args = parser.parse_args(argv)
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
            fit = identification.identify(u, y, mesh=mesh)
            wall = time.perf_counter() - start
            model = PreisachModel(fit.weights, mode='continuous', u_range=fit.input_range,
                                  y_range=fit.output_range)
            open_loop = float(np.max(np.abs(model.run(chirp(t_chirp)) - y_chirp)))
            model.reset()
            r, yc = closed_loop(model, true_w, chirp, t_chirp, args.gain)
            found = metrics.compute(t_chirp, r, r, yc, frequency=freq)
            for label, m in (('identified', found), ('true', rows['true']),
                             ('uniform', rows['uniform'])):
                bands = ' / '.join('-' if v is None else f'{v:.1e}'
                                   for v in m['band_max_abs_error'])
                head = (f'| {variant} | {mesh} | {wall:.1f} | {open_loop:.2e} '
                        if label == 'identified' else '| | | | ')
                print(f'{head}| {label} | {bands} |', flush=True)


if __name__ == '__main__':
    main()
