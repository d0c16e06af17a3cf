"""
Non-negative least squares on the normal equations, with Cholesky up/downdates (ROS-free).

:func:`nnls_gram` minimizes ``x' A x / 2 - b' x`` over ``x >= 0`` given the
Gram matrix ``A`` of the penalized normal equations.  Why not
``scipy.optimize.nnls``: it takes the design ``X`` (a dense row of every weight
per sample, so here a Cholesky factor of ``A`` would stand in for it), starts cold
every time (Lawson-Hanson adds one variable per iteration) and cannot be
started from a neighbouring penalty's free set; the search solves one problem
per candidate penalty and fold, each close to the previous one.  Measured on
the normal equations of one search step (mesh 30 with a piecewise ``R``: 495
unknowns, a 20 s excitation at 1 kHz; ``python scripts/benchmark_identify.py
--parts 4``, one BLAS thread, a 2-core machine at load 2.5): this solver 10-11
ms cold and 2.4-4.2 ms warm-started from the neighbouring penalty's free set,
``scipy.optimize.nnls`` on the Cholesky factor of the same equations 28-33 ms
(the factor included), the solutions equal to 3e-6 (1e-12 at penalty 1e-3).
"""

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['nnls_gram', 'PIVOT_CHANCES']


def _factor(A, idx):
    """Return the lower Cholesky factor of ``A[idx, idx]``."""
    from scipy import linalg
    if not len(idx):
        return np.zeros((0, 0))
    return linalg.cholesky(np.take(np.take(A, idx, 0), idx, 1), lower=True,
                           check_finite=False)


def _factor_solve(L, rhs):
    """Return ``(L L')^-1 rhs``."""
    from scipy import linalg
    if not len(rhs):
        return rhs
    half = linalg.solve_triangular(L, rhs, lower=True, check_finite=False)
    return linalg.solve_triangular(L, half, lower=True, trans='T', check_finite=False)


def _factor_delete(L, positions):
    """
    Return the Cholesky factor without the variables at ``positions`` (of the factor's order).

    Their rows leave the factor; each later row then reaches past the diagonal by
    the number of rows deleted before it, which one Householder reflection of
    those columns folds back: one pass for all of them, ``O(F^2 d)`` for ``d``
    variables instead of a new factor.
    """
    positions = np.unique(positions)
    reach = np.delete(np.arange(len(L)), positions)    # the last nonzero column of kept rows
    R = np.empty((len(L), len(reach)))      # their transpose, rows contiguous, by slices
    for k, (lo, hi) in enumerate(zip(np.r_[-1, positions] + 1, np.r_[positions, len(L)])):
        R[:, lo - k:hi - k] = L.T[:, lo:hi]
    for k in range(int(positions[0]), R.shape[1]):
        s = R[k:reach[k] + 1, k]
        norm = math.sqrt(float(s @ s))
        u = s.copy()
        u[0] = -float(s[1:] @ s[1:]) / (s[0] + norm) if s[0] > 0.0 else s[0] - norm
        if u @ u > 0.0:
            block = R[k:reach[k] + 1, k:]
            block -= np.outer(u * (2.0 / float(u @ u)), u @ block)
    return R[:R.shape[1]].T


def _factor_append(L, A, idx, new):
    """Return the Cholesky factor of the free set ``idx`` grown by ``new``, None if singular."""
    from scipy import linalg
    R = linalg.solve_triangular(L, A[np.ix_(idx, new)], lower=True, check_finite=False) \
        if len(idx) else np.zeros((0, len(new)))
    try:
        corner = linalg.cholesky(A[np.ix_(new, new)] - R.T @ R, lower=True, check_finite=False)
    except linalg.LinAlgError:
        return None
    grown = np.zeros((len(idx) + len(new),) * 2, order='F')
    grown[:len(idx), :len(idx)], grown[len(idx):, :len(idx)] = L, R.T
    grown[len(idx):, len(idx):] = corner
    return grown


#: Full exchanges the block pivoting of :func:`nnls_gram` tries without reducing
#: the number of infeasible variables before it exchanges one at a time.
PIVOT_CHANCES = 3


def nnls_gram(A: NDArray[np.floating], b: NDArray[np.floating], passive: ArrayLike | None = None
              ) -> tuple[NDArray[np.floating], NDArray[np.bool_]]:
    """
    Minimize ``x' A x / 2 - b' x`` over ``x >= 0`` (NNLS on its Gram matrix ``A``).

    Block principal pivoting (J. J. Judice and F. M. Pires, Comput. Oper. Res. 21,
    1994; J. Kim and H. Park, SIAM J. Sci. Comput. 33, 2011): solve on the free
    set, then exchange at once every infeasible variable (free and negative, or
    bound with a negative gradient ``A x - b``); after :data:`PIVOT_CHANCES`
    exchanges that do not lower their number, only the last one, which ends it
    in finitely many steps.  The Cholesky factor of the free set is updated
    (rows appended by blocks, rows deleted in one pass of reflections) when few
    variables change, refactored otherwise.  ``passive`` (the free set of a
    previous solution, e.g. of a neighbouring penalty; default all) starts it
    warm.  ``A`` must be symmetric positive definite.  Returns ``(x, passive)``.
    """
    size = len(b)
    tol = 1e-10 * max(float(np.abs(b).max()), 1e-300)
    free = np.ones(size, bool) if passive is None else np.array(passive, bool)
    order = np.flatnonzero(free)
    L = _factor(A, order)
    x = np.zeros(size)
    fewest, chances = size + 1, PIVOT_CHANCES
    for _ in range(3 * size + 10):
        x[:] = 0.0
        x[order] = _factor_solve(L, b[order])
        wrong = np.where(free, x < 0.0, A @ x - b < -tol)
        count = int(wrong.sum())
        if not count:
            break
        if count < fewest:
            fewest, chances = count, PIVOT_CHANCES
        elif chances:
            chances -= 1
        else:
            wrong[:np.flatnonzero(wrong)[-1]] = False
        free ^= wrong
        leave = np.flatnonzero(~free[order])
        enter = np.flatnonzero(wrong & free)
        grown = None
        if 20 * len(leave) + 2 * len(enter) <= len(order):     # cheaper than a new factor
            if len(leave):
                L, order = _factor_delete(L, leave), np.delete(order, leave)
            grown = _factor_append(L, A, order, enter) if len(enter) else L
        if grown is None:
            order = np.flatnonzero(free)
            grown = _factor(A, order)
        else:
            order = np.r_[order, enter]
        L = grown
    x = np.maximum(x, 0.0)
    return x, x > 0.0
