"""
``preisach-ff figures``: every figure of the paper (Figs. 2, 4-8) and two beyond it.

Drawn with :mod:`preisach_ff.app.plots` from the package's code: Figs. 4 and 5
are the error transfer functions of section IV (:mod:`preisach_ff.core.metrics`);
Figs. 2 and 6 show the two densities and their loops; Figs. 7 and 8 rerun the paper scenarios of
section V.  Beyond the paper: ``eps(nu)`` for the discrete (staircase) model
against the C0-continuous one, and the 10 Hz error against the gain K, which
shows the bandwidth growing with K only when the model output is continuous.
"""

import math
import os

import numpy as np

from ..core import metrics
from ..core.preisach import PreisachModel
from ..experiment import build, params_file, schema, simulation
from . import plots

plt = plots.pyplot()

__all__ = ['generate', 'error_at_10hz']

_DENSITIES = ('uniform', 'gaussian')


def _scenario(density, signal, quick, **overrides):
    params = params_file.load_config(params_file.packaged_config(f'paper_{density}_{signal}.yaml'))
    if quick:
        overrides.setdefault('mesh', 60)
        overrides.setdefault('method', 'implicit')
        ref = params['reference_generator']
        ref['duration'] = 2.0
        ref['f1'] = 2.0
    params = simulation.apply_overrides(params, **overrides)
    return simulation.simulate(params)


def _fig2(out, quick):
    n = 60 if quick else 400
    t = np.linspace(0.0, 4.0, 2001)
    u = -np.cos(2 * math.pi * t) * (1.0 - 0.18 * t)
    fig, axes = plt.subplots(2, 2, figsize=(9, 7))
    for col, name in enumerate(_DENSITIES):
        model = PreisachModel(_weights(name, n))
        y = model.run(u)
        axes[0, col].plot(u, y, lw=0.8)
        axes[0, col].set(xlabel='u', ylabel='y', title=f'({"ab"[col]}) {name} density loops')
        axes[1, col].plot(t, u, 'k', lw=0.6, label='input u')
        axes[1, col].plot(t, y, color='0.5', lw=2, label='output y')
        axes[1, col].set(xlabel='time (s)', title=f'({"cd"[col]}) time series')
        axes[1, col].legend(fontsize=7)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return plots.save(fig, os.path.join(out, 'fig2_hysteresis_examples.png'))


def _weights(name, n):
    values = dict(schema.defaults('compensator'), mesh=n, density=name)
    return build.build_weights(values)


def _fig4(out):
    w = np.logspace(-1, 6, 400)
    fig, ax = plt.subplots(figsize=(7, 4))
    for slope in (0.1, 1.0, 10.0):
        gain_db = 20 * np.log10(np.abs(metrics.error_transfer_linear(w, 1000.0, slope)))
        ax.semilogx(w, gain_db, label=f'A = {slope:g}')
    ax.set(xlabel='$\\omega$ (rad/s)', ylabel='$|E_l(j\\omega)|$ (dB)',
           title='Fig. 4: linear loop error, K = 1000')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend()
    return plots.save(fig, os.path.join(out, 'fig4_error_linear.png'))


def _fig5(out):
    w = np.logspace(-3, 5, 600)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for w0 in (0.1, 1.0, 10.0):
        gain_db = 20 * np.log10(np.abs(metrics.error_transfer_lag(w, 1000.0, 1.0, w0)))
        line, = ax1.semilogx(w, gain_db, label=f'$\\omega_0$ = {w0:g} rad/s')
        ax1.axvline(w0, color=line.get_color(), lw=2, alpha=0.4)
        ax2.semilogx(w, np.degrees(np.angle(metrics.lag(w, w0))), color=line.get_color())
    ax1.set(ylabel='$|E_h(j\\omega)|$ (dB)', title='Fig. 5: loop error with hysteresis lag '
            '$F$, K = 1000, A = 1, $\\delta$ = 2.5')
    ax2.set(xlabel='$\\omega$ (rad/s)', ylabel='$\\angle F(j\\omega)$ (deg)')
    for ax in (ax1, ax2):
        ax.grid(True, which='both', alpha=0.3)
    ax1.legend(fontsize=8)
    return plots.save(fig, os.path.join(out, 'fig5_error_hysteresis.png'))


def _fig6(out, quick):
    n = 60 if quick else 400
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, name in zip(axes, _DENSITIES):
        w = np.where(np.tril(np.ones((n, n))) > 0, _weights(name, n), np.nan)
        image = ax.imshow(w, origin='lower', extent=(-1, 1, -1, 1), cmap='viridis')
        ax.set(xlabel='$\\beta$', ylabel='$\\alpha$', title=f'{name} density, n = {n}')
        fig.colorbar(image, ax=ax, shrink=0.8)
    return plots.save(fig, os.path.join(out, 'fig6_densities.png'))


def _fig7(out, quick):
    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    for col, name in enumerate(_DENSITIES):
        run = _scenario(name, 'zigzag', quick)
        axes[0, col].plot(run.r[:, 0], run.u[:, 0], lw=0.6)
        axes[0, col].set(xlabel='r', ylabel='u', title=f'({"ab"[col]}) {name}: (r, u)')
        axes[1, col].plot(run.r[:, 0], run.y[:, 0], lw=0.6)
        axes[1, col].set(xlabel='r', ylabel='y', title=f'({"cd"[col]}) {name}: (r, y)')
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return plots.save(fig, os.path.join(out, 'fig7_zigzag.png'))


def _fig8_and_modes(out, quick):
    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    fig_m, axes_m = plt.subplots(1, 2, figsize=(10, 4))
    for col, name in enumerate(_DENSITIES):
        for mode in ('discrete', 'continuous'):
            run = _scenario(name, 'chirp', quick, mode=mode)
            gain = run.info['gain']
            err = np.abs(run.r[:, 0] - run.y[:, 0])
            if mode == 'discrete':
                plots.plot_error_vs_frequency(axes[0, col], run.t, run.frequency, err,
                                              '|r - y|', gain, 0.9)
                axes[0, col].set_title(f'({"ab"[col]}) {name}: $\\varepsilon(\\nu)$')
                axes[1, col].plot(run.r[:, 0], run.y[:, 0], lw=0.6)
                axes[1, col].set(xlabel='r', ylabel='y', title=f'({"cd"[col]}) {name}: (r, y)')
                axes[1, col].grid(True, alpha=0.3)
            plots.plot_error_vs_frequency(axes_m[col], run.t, run.frequency, err,
                                          f'{mode} |r - y|',
                                          gain if mode == 'continuous' else None, 0.9)
        axes_m[col].set_title(f'{name}: discrete vs continuous model')
    return [plots.save(fig, os.path.join(out, 'fig8_chirp.png')),
            plots.save(fig_m, os.path.join(out, 'beyond_discrete_vs_continuous.png'))]


def error_at_10hz(mode, gain, mesh=400, density='uniform', periods=10):
    """
    Return max ``|r - y|`` for a 0.9-amplitude 10 Hz sine, implicit method at 1 kHz.

    The first period is left out (the loop starts from ``u0 = 0``).
    """
    params = params_file.load_config(params_file.packaged_config(f'paper_{density}_chirp.yaml'))
    params['reference_generator'].update(signal='sine', frequency=10.0, amplitude=0.9,
                                         duration=periods / 10.0)
    params = simulation.apply_overrides(params, mode=mode, method='implicit', gain=gain,
                                        mesh=mesh)
    run = simulation.simulate(params)
    keep = run.t >= 0.1
    return float(np.max(np.abs(run.r[keep, 0] - run.y[keep, 0])))


def _gain_sweep(out, quick):
    gains = np.logspace(math.log10(6000.0), math.log10(600000.0), 4 if quick else 7)
    mesh = 60 if quick else 400
    fig, ax = plt.subplots(figsize=(7, 4))
    for mode in ('discrete', 'continuous'):
        eps = [error_at_10hz(mode, k, mesh, periods=3 if quick else 10) for k in gains]
        ax.loglog(gains, eps, 'o-', label=f'{mode} model')
    ax.loglog(gains, metrics.error_bound(10.0, gains, 0.9), 'k--',
              label='bound |r| |E_l(j 2$\\pi$ 10)|, A = 1')
    ax.set(xlabel='gain K (1/s)', ylabel='max |r - y| at 10 Hz',
           title=f'10 Hz error against K (implicit, n = {mesh})')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    return plots.save(fig, os.path.join(out, 'beyond_error_vs_gain.png'))


def generate(out, quick=False):
    """Write every figure into ``out``; return the paths."""
    os.makedirs(out, exist_ok=True)
    paths = [_fig2(out, quick), _fig4(out), _fig5(out), _fig6(out, quick), _fig7(out, quick)]
    paths += _fig8_and_modes(out, quick)
    paths.append(_gain_sweep(out, quick))
    return paths
