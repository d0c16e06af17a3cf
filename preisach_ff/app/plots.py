"""
Every figure the package draws: of a compensation run, of an identification.

A run: per channel the paper's Figs. 7 and 8 and time series, for many channels
the error distribution and the worst channels (:func:`plot_results`, the
``--figures`` choices :data:`FIGURES`).  An identification: the plane, the
held-out prediction and the loops (:func:`plot_identification`).  The paper's
own figure set (``preisach-ff figures``) is drawn with these helpers in
:mod:`preisach_ff.app.figures`.

Uses matplotlib's non-interactive Agg backend, so it works without a display;
matplotlib is imported with the first figure (:func:`pyplot`), so the commands'
parsers can take :data:`FIGURES` from here cheaply.
"""

import os

import numpy as np

from ..core import metrics

__all__ = ['pyplot', 'plot_results', 'plot_run', 'plot_summary', 'plot_error_vs_frequency',
           'plot_identification', 'save', 'WORST', 'FIGURES', 'PER_CHANNEL_FIGURES']

#: The choices of ``--figures``: per channel (and a summary), a summary, none.
FIGURES = ('all', 'summary', 'none')
#: Most channels that get their own figures by default; more get the summary only.
PER_CHANNEL_FIGURES = 4
#: Channels whose errors :func:`plot_summary` draws over time (the largest ``max |r - y|``).
WORST = 3


def pyplot():
    """Return ``matplotlib.pyplot`` on the Agg backend (imported on first use)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save(fig, path):
    """Write a figure as PNG, close it and return the path."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches='tight')
    pyplot().close(fig)
    return path


def plot_results(out_dir, run, per_channel, figures=None):
    """
    Write the figures of a run (its per-channel ``metrics``) into ``out_dir``; return the paths.

    ``figures`` (:data:`FIGURES`): ``all`` writes each channel's figures (the
    first channel's into ``out_dir``, the others' into ``out_dir/<channel>``)
    and, for several channels, ``summary.png``; ``summary`` only
    ``summary.png``; ``none`` none.  Default ``all`` up to
    :data:`PER_CHANNEL_FIGURES` channels, else ``summary``.
    """
    if figures is None:
        figures = 'all' if len(run.channels) <= PER_CHANNEL_FIGURES else 'summary'
    if figures not in FIGURES:
        raise ValueError(f'figures must be one of {FIGURES}, not {figures!r}')
    info, paths = run.info, []
    known = {k: '?' if info.get(k) is None else f'{info[k]:g}' if k == 'gain'
             else info[k] for k in ('density', 'mode', 'method', 'gain', 'mesh')}
    title = '{density} density, {mode} model, {method}, K={gain}, n={mesh}'.format(**known)
    if figures == 'summary' or (figures == 'all' and len(run.channels) > 1):
        paths.append(plot_summary(os.path.join(out_dir, 'summary.png'), run, per_channel,
                                  f'{len(run.channels)} channels: {title}')[0])
    if figures == 'all':
        for k, name in enumerate(run.channels):
            target = out_dir if k == 0 else os.path.join(out_dir, name)
            paths += plot_run(target, run.t, run.r[:, k], run.u[:, k], run.y_model[:, k],
                              run.y[:, k], run.frequency, info.get('gain'),
                              info.get('amplitude'), f'{name}: {title}')
    return paths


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
    fig, (ax1, ax2) = pyplot().subplots(1, 2, figsize=(9, 4))
    ax1.plot(r, u, lw=0.6)
    ax1.set(xlabel='reference r', ylabel='command u', title='(r, u): the inverse hysteresis')
    ax2.plot(r, y, lw=0.6)
    ax2.plot([r.min(), r.max()], [r.min(), r.max()], 'k:', lw=0.8)
    ax2.set(xlabel='reference r', ylabel='output y', title='(r, y): compensated')
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    paths.append(save(fig, os.path.join(out_dir, 'loops.png')))

    fig, axes = pyplot().subplots(3, 1, figsize=(9, 7), sharex=True)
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
        fig, ax = pyplot().subplots(figsize=(7, 4))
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
    fig, (ax1, ax2) = pyplot().subplots(1, 2, figsize=(11, 4))
    both = np.maximum(np.r_[errors, model], 1e-12)
    bins = np.geomspace(both.min(), both.max() * (1 + 1e-9), 31) \
        if both.max() > both.min() else 30
    ax1.hist(np.maximum(errors, 1e-12), bins=bins, alpha=0.7, label='max |r - y|')
    ax1.hist(np.maximum(model, 1e-12), bins=bins, alpha=0.7, label='max |r - y*|')
    if both.max() > both.min():
        ax1.set_xscale('log')
        from matplotlib.ticker import NullFormatter
        ax1.xaxis.set_minor_formatter(NullFormatter())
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


def plot_identification(out_dir, name, t, u, y, fit, model):
    """
    Write the figures of an identification into ``out_dir``; return the paths.

    ``density.png``: the identified plane (``fit.weights`` on its input range)
    and the reversible part ``R`` of ``model``; ``validation.png``: measured and
    predicted output over the held-out part and their difference;
    ``loops.png``: the ``(u, y)`` loops, measured and predicted.
    """
    from ..core import density
    edges = density.edges(fit.mesh)
    lo, hi = fit.input_range
    scale = 0.5 * (hi - lo)
    e = lo + (edges + 1.0) * scale
    w = np.ma.masked_where(np.triu(np.ones_like(fit.weights), 1) > 0, fit.weights)
    fig, (ax, side) = pyplot().subplots(1, 2, figsize=(11, 4.5), layout='constrained',
                                        gridspec_kw={'width_ratios': [1.25, 1.0]})
    mesh = ax.pcolormesh(e, e, w, shading='flat', cmap='viridis')
    fig.colorbar(mesh, ax=ax, label='weight')
    share = fit.metrics['reversible_share']
    ax.set(xlabel='beta (input units)', ylabel='alpha (input units)', aspect='equal',
           title=f'{name}: density, M = {fit.mesh}, {fit.mode}, {1 - share:.1%} of the range')
    grid = np.linspace(lo, hi, 401)
    side.plot(grid, model.reversible_output(grid), color='C1')
    side.set(xlabel='input u', ylabel='R(u) (output units, about mid-range)',
             title=f'reversible part R ({share:.1%} of the output range)')
    side.grid(True, alpha=0.3)
    paths = [save(fig, os.path.join(out_dir, 'density.png'))]

    k = np.arange(len(u)) if t is None else t
    kept = slice(fit.start, None)
    val = slice(fit.split, None)
    pred = fit.prediction
    fig, axes = pyplot().subplots(2, 1, figsize=(9, 6), sharex=True)
    vk = k[val]
    pv = pred[fit.split - fit.start:]
    axes[0].plot(vk, y[val], lw=0.8, label='measured y')
    axes[0].plot(vk, pv, lw=0.8, ls='--', label='predicted y')
    axes[1].plot(vk, y[val] - pv, lw=0.6, color='C3', label='measured - predicted')
    axes[1].set_xlabel('sample' if t is None else 'time (s)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_title(f'{name}: validation part ({len(vk)} samples)')
    paths.append(save(fig, os.path.join(out_dir, 'validation.png')))

    fig, ax = pyplot().subplots(figsize=(6, 5))
    ax.plot(u[kept], y[kept], lw=0.6, label='measured')
    ax.plot(u[kept], pred, lw=0.6, ls='--', label='predicted')
    ax.set(xlabel='command u', ylabel='output y', title=f'{name}: (u, y) loops')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    paths.append(save(fig, os.path.join(out_dir, 'loops.png')))
    return paths
