"""
Figures of a compensation run: per channel and a summary of many channels.

Per channel the paper's Figs. 7 and 8 and time series; for many channels the error
distribution and the worst channels.

Uses matplotlib's non-interactive Agg backend, so it works without a display.
"""

import os

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core import metrics  # noqa: E402

__all__ = ['plot_run', 'plot_summary', 'plot_error_vs_frequency', 'save', 'WORST']

#: Channels whose errors :func:`plot_summary` draws over time (the largest ``max |r - y|``).
WORST = 3


def save(fig, path):
    """Write a figure as PNG, close it and return the path."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches='tight')
    plt.close(fig)
    return path


def plot_error_vs_frequency(ax, t, frequency, error, label, gain=None, amplitude=None):
    """
    Plot ``eps(nu) = |r - y|`` over the chirp frequency, with the section IV bound.

    The first ``metrics.SETTLE_S`` of the run (the loop settling from ``u0``) is left
    out, as in the metrics.
    """
    t, frequency, error = (np.asarray(a, dtype=float) for a in (t, frequency, error))
    sel = (frequency > 0) & metrics.settled(t)
    ax.loglog(frequency[sel], np.maximum(error[sel], 1e-12), lw=0.6, label=label)
    if gain is not None and amplitude is not None:
        nu = np.logspace(np.log10(frequency[sel].min()), np.log10(frequency.max()), 100)
        ax.loglog(nu, metrics.error_bound(nu, gain, amplitude), 'k--', lw=1,
                  label=f'bound |r| |E_l(j2$\\pi\\nu$)|, K={gain:g}, A=1')
    ax.set_xlabel('chirp frequency $\\nu$ (Hz)')
    ax.set_ylabel('$\\varepsilon = |r - y|$')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7)


def plot_run(out_dir, t, r, u, y_model, y, frequency=None, gain=None, amplitude=None,
             title=''):
    """
    Write the figures of one channel of a run into ``out_dir``; return the paths.

    ``loops.png``: (r, u) and (r, y) as in Figs. 7-8; ``time_series.png``: r, u,
    y, y* and the errors over time; ``error_vs_frequency.png`` (chirps only):
    ``eps(nu)`` and ``|r - y*|`` with the bound of section IV.
    """
    t, r, u, y_model, y = (np.asarray(a, dtype=float) for a in (t, r, u, y_model, y))
    paths = []
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 4))
    ax1.plot(r, u, lw=0.6)
    ax1.set(xlabel='reference r', ylabel='command u', title='(r, u): the inverse hysteresis')
    ax2.plot(r, y, lw=0.6)
    ax2.plot([r.min(), r.max()], [r.min(), r.max()], 'k:', lw=0.8)
    ax2.set(xlabel='reference r', ylabel='output y', title='(r, y): compensated')
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    paths.append(save(fig, os.path.join(out_dir, 'loops.png')))

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axes[0].plot(t, r, label='r', lw=0.8)
    axes[0].plot(t, y, label='y', lw=0.6)
    axes[0].plot(t, y_model, label='y*', lw=0.6, ls='--')
    axes[1].plot(t, u, label='u', lw=0.8, color='C3')
    axes[2].plot(t, r - y, label='r - y', lw=0.6)
    axes[2].plot(t, r - y_model, label='e = r - y*', lw=0.6)
    keep = metrics.settled(t)
    if np.any(keep):   # scale the errors past the settling from u0
        peak = max(np.max(np.abs(r - y)[keep]), np.max(np.abs(r - y_model)[keep]))
        axes[2].set_ylim(-1.1 * peak - 1e-12, 1.1 * peak + 1e-12)
    axes[2].set_xlabel('time (s)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper left', fontsize=7)
    fig.suptitle(title)
    paths.append(save(fig, os.path.join(out_dir, 'time_series.png')))

    if frequency is not None:
        frequency = np.asarray(frequency, dtype=float)
        fig, ax = plt.subplots(figsize=(7, 4))
        plot_error_vs_frequency(ax, t, frequency, np.abs(r - y), '|r - y|', gain, amplitude)
        ax.loglog(frequency[keep], np.maximum(np.abs(r - y_model)[keep], 1e-12), lw=0.5,
                  alpha=0.7, label='|r - y*|')
        ax.legend(fontsize=7)
        ax.set_title(title)
        paths.append(save(fig, os.path.join(out_dir, 'error_vs_frequency.png')))
    return paths


def plot_summary(path, run, per_channel, title=''):
    """
    Write ``summary.png`` of a run of many channels; return ``(path, worst channels)``.

    Left: the distribution over the channels of ``max |r - y|`` and
    ``max |r - y*|`` (after the settling, as in the metrics); right: ``|r - y|``
    over time of the :data:`WORST` channels with the largest ``max |r - y|``.
    """
    errors = np.array([m['max_abs_error'] for m in per_channel])
    model = np.array([m['model_max_abs_error'] for m in per_channel])
    order = np.argsort(-errors, kind='stable')[:WORST]
    worst = [run.channels[k] for k in order.tolist()]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    both = np.maximum(np.r_[errors, model], 1e-12)
    bins = np.geomspace(both.min(), both.max() * (1 + 1e-9), 31) \
        if both.max() > both.min() else 30
    ax1.hist(np.maximum(errors, 1e-12), bins=bins, alpha=0.7, label='max |r - y|')
    ax1.hist(np.maximum(model, 1e-12), bins=bins, alpha=0.7, label='max |r - y*|')
    if both.max() > both.min():
        ax1.set_xscale('log')
        ax1.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax1.set(xlabel='error per channel', ylabel='channels',
            title=f'{len(per_channel)} channels')
    ax1.legend(fontsize=7)
    keep = metrics.settled(run.t)
    for k, name in zip(order.tolist(), worst):
        ax2.semilogy(run.t[keep], np.maximum(np.abs(run.r[keep, k] - run.y[keep, k]), 1e-12),
                     lw=0.5, label=f'{name} (max {errors[k]:.2e})')
    ax2.set(xlabel='time (s)', ylabel='|r - y|', title=f'the {len(worst)} worst channels')
    ax2.legend(fontsize=7)
    for ax in (ax1, ax2):
        ax.grid(True, which='both', alpha=0.3)
    fig.suptitle(title)
    return save(fig, path), worst
