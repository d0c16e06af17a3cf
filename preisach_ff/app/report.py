"""Reports of a run: the metrics table, metrics.json and the figures (:mod:`.plots`)."""

import json
import os
import sys

from ..core.metrics import SETTLE_S

__all__ = ['print_summary', 'print_models', 'write_results']


def print_summary(results, out=None):
    """Print a table of the error metrics, one row per channel (to ``out``, default stdout)."""
    out = out or sys.stdout
    print(f'{"channel":12s} {"samples":>8s} {"max|r-y|":>10s} {"rms(r-y)":>10s} '
          f'{"max|r-y*|":>10s}', file=out)
    for m in results:
        print(f'{m["channel"]:12s} {m["samples"]:8d} {m["max_abs_error"]:10.3e} '
              f'{m["rms_error"]:10.3e} {m["model_max_abs_error"]:10.3e}', file=out)
        if 'band_edges_hz' in m:
            edges = m['band_edges_hz']
            print('  band (Hz)   max|r-y|   max|r-y*|', file=out)
            for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
                a, b = m['band_max_abs_error'][k], m['model_band_max_abs_error'][k]
                cells = ['-' if v is None else f'{v:.3e}' for v in (a, b)]
                print(f'  {lo:4g}-{hi:<5g} {cells[0]:>10s} {cells[1]:>10s}', file=out)


def print_models(run, out=None):
    """
    Print the errors per model of a run with live swaps (nothing without).

    Each row says which samples the model answered (``samples``: first-last
    index, from/to in s) and how many of them its errors score (``scored``): as
    in the summary, the run's first ``SETTLE_S`` (the start-up transient) is left
    out (:meth:`~preisach_ff.experiment.run.Run.per_model`).
    """
    if len(run.models) < 2:
        return
    out = out or sys.stdout
    print(f'{"model":6s} {"samples":>13s} {"from (s)":>9s} {"to (s)":>9s} {"scored":>7s} '
          f'{"channel":12s} {"max|r-y|":>10s} {"rms(r-y)":>10s} {"max|y-y*|":>10s}  digest',
          file=out)
    for m in run.per_model():
        answered = f'{m["first"]}-{m["end"] - 1}'
        for name, e in m['channels'].items():
            cells = ['-' if e[key] is None else f'{e[key]:.3e}'
                     for key in ('max_abs_error', 'rms_error', 'model_max_abs_error')]
            print(f'{m["swaps"]:6d} {answered:>13s} {m["t_from"]:9.3f} {m["t_to"]:9.3f} '
                  f'{m["scored"]:7d} {name:12s} {cells[0]:>10s} {cells[1]:>10s} '
                  f'{cells[2]:>10s}  {str(m["digests"].get(name))[:12]}', file=out)
    print(f'(errors after the first {SETTLE_S * 1e3:g} ms of the run, as in the summary)',
          file=out)


def write_results(out_dir, run, config_path, extra=None, figures=None):
    """
    Write metrics.json and the figures of a run; return the per-channel metrics.

    ``figures`` is one of :data:`~preisach_ff.app.plots.FIGURES`, drawn by
    :func:`~preisach_ff.app.plots.plot_results`.
    """
    from . import plots
    os.makedirs(out_dir, exist_ok=True)
    per_channel = [run.metrics(name) for name in run.channels]
    result = dict(per_channel[0])
    result['config'] = os.fspath(config_path)
    if len(per_channel) > 1:
        result['channels'] = per_channel
    if len(run.models) > 1:
        result['per_model'] = run.per_model()
    result.update(extra or {})
    with open(os.path.join(out_dir, 'metrics.json'), 'w') as f:
        json.dump(result, f, indent=2)
    plots.plot_results(out_dir, run, per_channel, figures)
    return per_channel
