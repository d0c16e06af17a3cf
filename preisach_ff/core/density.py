"""
Preisach density on the discrete (beta, alpha) mesh (paper section III and V).

A density is an ``n x n`` array ``weights`` whose entry ``weights[i, j]`` is the
weight of the hysteron with thresholds ``alpha = c_i`` and ``beta = c_j``, where
``c_k = -1 + (k + 0.5) * 2 / n`` are the cell centres of the normalized plane.
Only the lower triangle ``i >= j`` (``alpha >= beta``) carries hysterons, so a mesh
of ``n`` holds ``n (n + 1) / 2`` of them (80200 for the paper's ``n = 400``).
Entries above the diagonal are ignored.  Weights are normalized to sum to one so
that saturation gives the ends of the output range (the condition under eq. (3)).
"""

import os

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['centers', 'edges', 'uniform', 'gaussian', 'check_gaussian', 'load', 'validate',
           'resample']


def centers(n: int) -> NDArray[np.floating]:
    """Return the hysteron thresholds ``c_k = -1 + (k + 0.5) * 2 / n``."""
    return -1.0 + (np.arange(n) + 0.5) * (2.0 / n)


def edges(n: int) -> NDArray[np.floating]:
    """Return the ``n + 1`` cell edges ``-1 + 2 k / n`` of the normalized plane."""
    return -1.0 + np.arange(n + 1) * (2.0 / n)


def _mesh_size(n):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f'mesh size must be a positive integer, got {n!r}')
    return int(n)


def validate(weights: ArrayLike) -> NDArray[np.floating]:
    """
    Check a density and return it as a normalized lower-triangular float array.

    Parameters
    ----------
    weights : array_like, shape (n, n)
        Hysteron weights, ``weights[i, j]`` for ``alpha = c_i``, ``beta = c_j``.

    Returns
    -------
    numpy.ndarray
        A copy with the upper triangle set to zero, scaled to sum to one.

    Raises
    ------
    ValueError
        If the array is not square 2-D, holds NaN/Inf or negative weights on the
        half-plane ``alpha >= beta``, or has no weight there at all.

    """
    w = np.array(weights, dtype=float)
    if w.ndim != 2 or w.shape[0] != w.shape[1] or w.shape[0] < 1:
        raise ValueError(f'density must be a square n x n array, got shape {w.shape}')
    w = np.tril(w)
    if not np.all(np.isfinite(w)):
        bad = np.argwhere(~np.isfinite(w))[0]
        raise ValueError(f'density has a non-finite weight at [i, j] = {bad.tolist()}')
    if np.any(w < 0.0):
        bad = np.argwhere(w < 0.0)[0]
        raise ValueError(
            f'density has a negative weight {w[tuple(bad)]:g} at [i, j] = {bad.tolist()}; '
            'Preisach weights must be >= 0')
    total = w.sum()
    if not total > 0.0:
        raise ValueError('density is all zero on alpha >= beta: no hysteron has weight')
    return w / total


def uniform(n: int) -> NDArray[np.floating]:
    """Uniform density ``rho = const``: every hysteron has the same weight (Fig. 6a)."""
    n = _mesh_size(n)
    return validate(np.ones((n, n)))


def check_gaussian(mean: ArrayLike, cov: ArrayLike
                   ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
    """
    Check the parameters of :func:`gaussian`; return them as arrays ``(mu, Sigma)``.

    Raises ``ValueError`` naming ``mean`` or ``cov`` and what is wrong with it.
    """
    mu = np.asarray(mean, dtype=float)
    sigma = np.asarray(cov, dtype=float)
    if mu.shape != (2,) or not np.all(np.isfinite(mu)):
        raise ValueError(f'gaussian mean must be two finite numbers (alpha, beta), got {mean!r}')
    if sigma.shape != (2, 2) or not np.all(np.isfinite(sigma)):
        raise ValueError(f'gaussian cov must be a finite 2 x 2 matrix, got {cov!r}')
    if not np.allclose(sigma, sigma.T):
        raise ValueError(f'gaussian cov must be symmetric, got {sigma.tolist()}')
    if np.linalg.eigvalsh(sigma).min() <= 0.0:
        raise ValueError(f'gaussian cov must be positive definite, got {sigma.tolist()}')
    return mu, sigma


def gaussian(n: int, mean: ArrayLike = (0.0, 0.0),
             cov: ArrayLike = ((0.1, 0.0), (0.0, 0.1))) -> NDArray[np.floating]:
    """
    Two-dimensional Gaussian density N(mu, Sigma) over (alpha, beta) (Fig. 6b).

    Parameters
    ----------
    n : int
        Mesh size.
    mean : (float, float)
        Mean ``(alpha, beta)`` in normalized coordinates.
    cov : 2 x 2 array_like
        Symmetric positive definite covariance in (alpha, beta) order.

    """
    n = _mesh_size(n)
    mu, sigma = check_gaussian(mean, cov)
    c = centers(n)
    d = np.stack(np.meshgrid(c - mu[0], c - mu[1], indexing='ij'), axis=-1)
    q = np.einsum('...i,ij,...j->...', d, np.linalg.inv(sigma), d)
    return validate(np.exp(-0.5 * q))


def load(path: str | os.PathLike[str]) -> NDArray[np.floating]:
    """Load an ``n x n`` density from a ``.npy`` or ``.csv`` file and validate it."""
    ext = os.path.splitext(str(path))[1].lower()
    if ext not in ('.npy', '.csv'):
        raise ValueError(f'density must be uniform, gaussian or a .npy/.csv file, got {path!r}')
    try:
        if ext == '.npy':
            data = np.load(path, allow_pickle=False)
        else:
            data = np.loadtxt(path, delimiter=',', ndmin=2)
        return validate(data)
    except (OSError, ValueError) as err:
        raise ValueError(f'density file {path}: {err}') from None


def _overlaps(new, old):
    """Return ``O[I, i]``, the length of new cell interval I inside old cell interval i."""
    hi = np.minimum(new[1:, None], old[None, 1:])
    lo = np.maximum(new[:-1, None], old[None, :-1])
    return np.maximum(hi - lo, 0.0)


def _ramp_integral(x, b0, b1):
    """Return the integral of ``clip(s, b0, b1) - b0`` over ``s <= x``."""
    x = np.asarray(x, dtype=float)
    inside = 0.5 * (np.clip(x, b0, b1) - b0) ** 2
    return inside + (b1 - b0) * np.maximum(x - b1, 0.0)


def resample(weights: ArrayLike, n: int) -> NDArray[np.floating]:
    """
    Resample a density onto mesh ``n``, each region of the plane keeping its weight.

    The weights are read as the cell-uniform density of the continuous model (each
    cell's weight spread evenly over its part of ``alpha >= beta``); a new cell
    gets the weight of that density over its own part.  So a continuous model on
    the resampled mesh equals the original one where ``n`` is a multiple of the
    original mesh, and the total weight is kept for any ``n``.
    """
    w = validate(weights)
    n = _mesh_size(n)
    m = w.shape[0]
    if m == n:
        return w
    old, new = edges(m), edges(n)
    h = 2.0 / m
    overlap = _overlaps(new, old)
    out = overlap @ (np.tril(w, -1) / (h * h)) @ overlap.T
    for i in range(m):        # diagonal cells: weight over their triangle only
        near = np.flatnonzero(overlap[:, i] > 0.0)
        a0 = np.maximum(new[near], old[i])
        a1 = np.minimum(new[near + 1], old[i + 1])
        # area of [a0, a1] x [b0, b1] below the diagonal, for every (I, J) pair
        area = (_ramp_integral(a1[:, None], a0[None, :], a1[None, :])
                - _ramp_integral(a0[:, None], a0[None, :], a1[None, :]))
        out[np.ix_(near, near)] += area * (w[i, i] / (0.5 * h * h))
    return validate(out)
