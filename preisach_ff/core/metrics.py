"""
Tracking-error metrics of a compensation run (section V, Fig. 8) and the loop error of section IV.

Section IV: the error transfer functions of the linear loop, eq. (8)
(:func:`error_transfer_linear`), and with the hysteresis lag ``F`` of eq. (9),
eq. (10) (:func:`lag`, :func:`error_transfer_lag`); :func:`error_bound` is the
bound they give a harmonic reference.

The compensation error is ``eps = r - y`` (plant) and the loop error
``e = r - y*`` (model, eq. (7)); both are taken at the reference sample times,
leaving out the first 10 ms (settling of the loop from ``u0``).  For a chirp,
the errors are also reported per band of the instantaneous frequency.
"""

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['BAND_EDGES_HZ', 'SETTLE_S', 'compute', 'error_bound', 'settled', 'chirp_frequency',
           'error_transfer_linear', 'lag', 'error_transfer_lag']

BAND_EDGES_HZ = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
SETTLE_S = 0.01


def settled(t: ArrayLike, settle: float = SETTLE_S) -> NDArray[np.bool_]:
    """Return the mask of the samples after the first ``settle`` seconds (1 ns slack)."""
    t = np.asarray(t, dtype=float)
    return t - t[0] >= settle - 1e-9 if t.size else np.zeros(0, bool)


def error_transfer_linear(w: ArrayLike, gain: float, slope: float) -> NDArray[np.complexfloating]:
    """Return ``E_l(j w) = j w / (j w + K A)``, eq. (8)."""
    jw = 1j * np.asarray(w, dtype=float)
    return jw / (jw + gain * slope)


def lag(w: ArrayLike, w0: float, delta: float = 2.5) -> NDArray[np.complexfloating]:
    """Return the lag ``F(j w) = (j w / (delta w0) + 1) / (j w delta / w0 + 1)``, eq. (9)."""
    jw = 1j * np.asarray(w, dtype=float)
    return (jw / (delta * w0) + 1.0) / (jw * delta / w0 + 1.0)


def error_transfer_lag(w: ArrayLike, gain: float, slope: float, w0: float,
                       delta: float = 2.5) -> NDArray[np.complexfloating]:
    """Return ``E_h(j w) = 1 / (1 + K A F(j w) / (j w))``, from eq. (10)."""
    jw = 1j * np.asarray(w, dtype=float)
    return 1.0 / (1.0 + gain * slope * lag(w, w0, delta) / jw)


def error_bound(frequency_hz: ArrayLike, gain: float, amplitude: float,
                slope: float = 1.0) -> NDArray[np.floating]:
    """
    Section IV bound of the loop error for a harmonic reference.

    ``|e| <= |r| |E_l(j w)|`` with ``E_l = j w / (j w + K A)`` of eq. (8) and
    ``w = 2 pi nu``; ``A = 1`` is the unity mapping of the normalized plane.
    """
    w = 2.0 * math.pi * np.asarray(frequency_hz, dtype=float)
    return amplitude * np.abs(error_transfer_linear(w, gain, slope))


def _band_max(err, freq, edges):
    out = []
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = k == len(edges) - 2
        sel = (freq >= lo) & ((freq <= hi) if last else (freq < hi))
        out.append(float(np.max(err[sel])) if np.any(sel) else None)
    return out


def compute(t: ArrayLike, r: ArrayLike, y_model: ArrayLike, y: ArrayLike,
            frequency: ArrayLike | None = None, settle: float = SETTLE_S,
            band_edges: Sequence[float] = BAND_EDGES_HZ) -> dict[str, Any]:
    """
    Compute the error metrics of one channel.

    Parameters
    ----------
    t, r, y_model, y : array_like
        Sample times, reference, model output ``y*`` and plant output ``y``.
    frequency : array_like, optional
        Instantaneous reference frequency per sample (chirp runs); adds the band
        entries ``band_edges_hz``, ``band_max_abs_error`` and
        ``model_band_max_abs_error`` (``None`` for an empty band).
    settle : float
        Leading interval left out (s).
    band_edges : sequence of float
        Frequency band edges (Hz).

    Returns
    -------
    dict
        ``max_abs_error``, ``rms_error``, ``model_max_abs_error``,
        ``model_rms_error``, ``samples`` and, for chirps, the band entries.

    """
    t = np.asarray(t, dtype=float)
    keep = settled(t, settle)
    if not np.any(keep):
        raise ValueError(f'no samples after the first {settle} s of settling')
    err = np.abs(np.asarray(r, float) - np.asarray(y, float))[keep]
    model_err = np.abs(np.asarray(r, float) - np.asarray(y_model, float))[keep]
    out: dict[str, Any] = {
        'samples': int(t.size),
        'max_abs_error': float(err.max()),
        'rms_error': float(np.sqrt(np.mean(err ** 2))),
        'model_max_abs_error': float(model_err.max()),
        'model_rms_error': float(np.sqrt(np.mean(model_err ** 2))),
    }
    if frequency is not None:
        freq = np.asarray(frequency, dtype=float)[keep]
        out['band_edges_hz'] = list(band_edges)
        out['band_max_abs_error'] = _band_max(err, freq, band_edges)
        out['model_band_max_abs_error'] = _band_max(model_err, freq, band_edges)
    return out


def chirp_frequency(t: ArrayLike, r: ArrayLike) -> NDArray[np.floating] | None:
    """
    Return the instantaneous frequency of a linear chirp from its zero crossings.

    The crossing times ``t_m`` have phase ``m / 2``; a least-squares fit of
    ``phi(t) = c0 + c1 t + c2 t^2`` gives ``nu(t) = c1 + 2 c2 t``.  Returns
    ``None`` when the reference does not look like a linear chirp (fewer than
    six crossings, a poor fit, or no sweep).
    """
    t, r = np.asarray(t, float), np.asarray(r, float)
    r = r - 0.5 * (r.max() + r.min())
    sign = np.signbit(r)
    k = np.nonzero(sign[1:] != sign[:-1])[0]
    if k.size < 6:
        return None
    crossings = t[k] - r[k] * (t[k + 1] - t[k]) / (r[k + 1] - r[k])
    phase = 0.5 * np.arange(k.size)
    coef = np.polyfit(crossings, phase, 2)
    residual = np.max(np.abs(np.polyval(coef, crossings) - phase))
    freq = np.polyval(np.polyder(coef), t)
    if residual > 0.1 or freq.min() <= 0 or freq.max() < 2 * freq.min():
        return None
    return freq
