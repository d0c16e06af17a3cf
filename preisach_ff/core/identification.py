"""
Identification of a Preisach model with a reversible part from measured data (ROS-free).

Once the memory path of the input is known, the output of the model
``y = H[u] + R(u)`` (eq. (3) plus a reversible part, see
:mod:`.preisach`) is linear in its weights:

    y(t) = y_min + sum_c v_c f_c(t) + sum_j r_j phi_j(u(t)),    v_c, r_j >= 0,

where ``f_c`` is the switched-up fraction of mesh cell ``c`` (the relay state in
``discrete`` mode, the share of the cell's part of ``alpha >= beta`` in ``P+`` in
``continuous`` mode) and ``phi_j`` the part of the input's piece ``j`` (of the
mesh's ``M`` pieces of the input range) below ``u``: the slopes of ``R`` are
unknowns of the same fit.  The weights are the non-negative least-squares fit of
the measured output, with the output offset ``y_min`` free, a smoothness penalty
``lambda |L v|^2`` on neighbouring cells (off-diagonal cells with their
off-diagonal neighbours, the diagonal cells along the diagonal) and one of its own
on neighbouring pieces of ``R`` (or ``R`` linear, all ``r_j`` equal).  The mesh,
both penalty weights and the linear or piecewise ``R`` are chosen by the RMS
of constrained (non-negative) fits on samples those fits did not see: the
held-out end of the record, fitted on the part before it, when that end has at
least :data:`CV_SAMPLES` samples; else (a shorter end, or ``holdout=0``) k-fold
blocks of the fitted part, each scored by the fit to the other blocks
(:func:`identify`).  No candidate is scored on the samples it was fitted to.

Memory stays bounded: the switched area ``P+`` of a sample is a signed sum of
Everett functions ``E(alpha, beta)`` over its stack of reversal points
(eqs. (4)-(6)), and each Everett function is a combination of at most eight
nodes of the cumulative table ``g`` (the Everett function on the mesh nodes),
so a sample's design row is sparse in ``g``.  Rows are stored as the stack
prefix shared by a run of samples plus the running branch term; the normal
equations are accumulated sparsely per block of samples and mapped onto the
weights by the cumulative sums ``g = C v``.  The non-negative least squares are
solved on the normal equations (:func:`nnls_gram`, warm-started across
penalties).

The saved weights follow :mod:`.density`: ``weights[i, j]`` for
``alpha = c_i >= beta = c_j``, normalized to sum to one; the reversible part
follows :func:`~preisach_ff.core.preisach.check_reversible` (its pieces as shares
of the output range); the input range maps onto ``[-1, 1]`` and the output range
is ``[y_min, y_min + sum v + sum r]`` (the outputs at negative and positive
saturation).
"""

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import density
from .preisach import MODES

__all__ = ['IdentificationError', 'Fit', 'identify', 'design', 'memory_start', 'nnls_gram',
           'reversible_columns', 'unexcited_fraction', 'MIN_SAMPLES', 'MAX_UNEXCITED',
           'MESHES', 'FOLDS', 'CV_SAMPLES']

#: Fewest samples a fit takes (training part, after the left-out start).
MIN_SAMPLES = 20
#: Largest share of the plane the data may leave unswitched before the fit is refused.
MAX_UNEXCITED = 0.5
#: Penalty weights tried, relative to trace(H) / trace(L^T L) of the normal equations.
LAMBDA_GRID = (0.0,) + tuple(10.0 ** k for k in range(-6, 1))


class IdentificationError(ValueError):
    """Data that cannot be fitted: one line saying why."""


def _tri(i, j):
    """Flat index of lower-triangle cell ``(i, j)``, ``i >= j``."""
    return i * (i + 1) // 2 + j


def _walk(x):
    """
    Walk the reversal-point memory of a normalized input path (wiping-out property).

    The memory starts at negative saturation.  Returns ``(segments, owner, hi, lo,
    sign)``: the distinct stacks (tuples of reversal inputs, oldest first), the
    stack index of each sample, and each sample's running branch term
    ``sign * E(hi, lo)`` (``+E(u, origin)`` rising, ``-E(origin, u)`` falling).
    """
    count = len(x)
    owner = np.empty(count, dtype=np.int64)
    hi, lo, sign = np.empty(count), np.empty(count), np.empty(count)
    segments = []
    stack, u, rising, changed = [-1.0], -1.0, True, True
    for k, xk in enumerate(x.tolist()):
        if xk != u:
            if xk >= 1.0 or xk <= -1.0:
                s = 1.0 if xk > 0.0 else -1.0
                stack, rising, changed = [s], s < 0.0, True
                xk = s
            else:
                up = xk > u
                if up != rising:
                    stack.append(u)
                    rising, changed = up, True
                while len(stack) > 1 and (xk >= stack[-2] if up else xk <= stack[-2]):
                    del stack[-2:]
                    changed = True
            u = xk
        if changed:
            segments.append(tuple(stack))
            changed = False
        owner[k] = len(segments) - 1
        origin = stack[-1]
        if rising:
            hi[k], lo[k], sign[k] = u, origin, 1.0
        else:
            hi[k], lo[k], sign[k] = origin, u, -1.0
    return segments, owner, hi, lo, sign


def _everett_terms(alpha, beta, n, mode):
    """
    Everett functions ``E(alpha, beta)`` as sparse combinations of ``g`` nodes.

    Returns ``(term, node, coefficient)`` triples: term ``k`` equals
    ``sum coefficient * g[node]`` with ``g`` flat over the triangle
    (``g[hi][lo]`` at ``_tri(hi - 1, lo)``).  Discrete mode follows the relay
    rule of :class:`~preisach_ff.core.preisach.PreisachModel` (a diagonal relay
    at ``u = alpha = beta`` is up); continuous mode its cell-uniform density.
    """
    alpha, beta = np.asarray(alpha, float), np.asarray(beta, float)
    k = np.arange(len(alpha))
    parts = []

    def add(mask, a, b, coef):
        """Add ``coef * g[a][b]`` for the terms in ``mask`` (zero nodes dropped)."""
        a, b = np.broadcast_to(a, k.shape)[mask], np.broadcast_to(b, k.shape)[mask]
        coef = np.broadcast_to(coef, k.shape)[mask]
        keep = (a >= 1) & (a <= n) & (b >= 0) & (b < a)
        parts.append((k[mask][keep], _tri(a[keep] - 1, b[keep]), coef[keep]))

    live = alpha > beta
    if mode == 'discrete':
        c = density.centers(n)
        a = np.searchsorted(c, alpha, side='right')
        b = np.searchsorted(c, beta, side='left')
        add(live, a, b, 1.0)
        tie = live & (b < a) & (b < n) & (c[np.minimum(b, n - 1)] == beta)
        add(tie, b + 1, b, -1.0)
    else:
        def cell(x):
            z = (x + 1.0) * (0.5 * n)
            i = np.clip(z.astype(np.int64), 0, n - 1)
            return i, z - i
        p, s = cell(alpha)
        q, t = cell(beta)
        same = live & (p == q)
        add(same, p + 1, p, (s - t) ** 2)
        off = live & (p > q)
        r = 1.0 - t
        for a, b, coef in ((p, q + 1, 1.0 - s - r + s * r),
                           (p + 1, q + 1, s - s * r),
                           (p + 1, p, s * s - s),
                           (p, q, r - s * r),
                           (q + 1, q, r * r - r),
                           (p + 1, q, s * r)):
            add(off, a, b, coef)
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return tuple(np.concatenate(v) for v in zip(*parts))


def _sparse_rows(owner_terms, alpha, beta, sign, rows, n, mode):
    """Return the CSR matrix (rows x nodes) of ``sum sign * E(alpha, beta)`` per owner row."""
    from scipy import sparse
    term, node, coef = _everett_terms(alpha, beta, n, mode)
    size = n * (n + 1) // 2
    return sparse.csr_matrix((coef * sign[term], (owner_terms[term], node)),
                             shape=(rows, size))


@dataclass
class Design:
    """
    The design of a fit in the node basis: row ``k`` is ``P[owner[k]] + Q[k]``.

    ``P`` holds one row per distinct memory stack (saturation base and the
    reversal-point terms), ``Q`` one per sample (the running branch term).
    """

    n: int
    mode: str
    P: Any
    Q: Any
    owner: np.ndarray
    stacks: int

    def rows(self, lo: int, hi: int) -> tuple[Any, Any]:
        """Return ``(S, Q)`` of samples ``lo:hi``: the stack indicator and branch rows."""
        from scipy import sparse
        count = hi - lo
        S = sparse.csr_matrix((np.ones(count), (np.arange(count), self.owner[lo:hi])),
                              shape=(count, self.stacks))
        return S, self.Q[lo:hi]

    def predict(self, g: NDArray[np.floating], lo: int, hi: int) -> NDArray[np.floating]:
        """Return ``sum_c v_c f_c`` of samples ``lo:hi`` for node values ``g = C v``."""
        S, Q = self.rows(lo, hi)
        return S @ (self.P @ g) + Q @ g


def design(x: ArrayLike, n: int, mode: str = 'continuous') -> Design:
    """
    Build the sparse design of a normalized input path ``x`` on mesh ``n``.

    Row ``k`` times the node values ``g = C v`` (:func:`cumulate`) is the weight
    of ``P+`` at sample ``k``, ``sum_c v_c f_c``, with the memory starting at
    negative saturation.
    """
    from scipy import sparse
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    x = np.clip(np.asarray(x, dtype=float), -1.0, 1.0)
    segments, owner, hi, lo, sign = _walk(x)
    Q = _sparse_rows(np.arange(len(x)), hi, lo, sign, len(x), n, mode)
    seg_owner, seg_hi, seg_lo, seg_sign = [], [], [], []
    base = np.zeros(len(segments))
    for s, stack in enumerate(segments):
        base[s] = 1.0 if stack[0] > 0.0 else 0.0
        for a, b in zip(stack[:-1], stack[1:]):
            seg_owner.append(s)
            seg_hi.append(max(a, b))
            seg_lo.append(min(a, b))
            seg_sign.append(1.0 if b > a else -1.0)
    P = _sparse_rows(np.array(seg_owner, np.int64), np.array(seg_hi), np.array(seg_lo),
                     np.array(seg_sign), len(segments), n, mode)
    full = np.flatnonzero(base)   # stacks from positive saturation: g[n][0] = sum v
    P = P + sparse.csr_matrix((base[full], (full, np.full(len(full), _tri(n - 1, 0)))),
                              shape=P.shape)
    return Design(n, mode, P.tocsr(), Q, owner, len(segments))


def _embed(flat, n):
    """Scatter triangle vectors (first axis) into ``n x n`` arrays (zeros above)."""
    i, j = np.tril_indices(n)
    out = np.zeros((n, n) + flat.shape[1:])
    out[i, j] = flat
    return out


def cumulate(v: ArrayLike, n: int) -> NDArray[np.floating]:
    """Return ``g = C v``: ``g[hi][lo] = sum of v[i, j] over lo <= j <= i < hi`` (flat)."""
    w = _embed(np.asarray(v, dtype=float), n)
    g = np.cumsum(np.cumsum(w[:, ::-1], axis=1)[:, ::-1], axis=0)
    return g[np.tril_indices(n)]


def _cumulate_t(d, n, block=256):
    """Return ``C^T d`` for the columns of a (triangle x k) array, in column blocks."""
    i, j = np.tril_indices(n)
    out = np.empty_like(d)
    for start in range(0, d.shape[1], block):
        e = _embed(d[:, start:start + block], n)
        e = np.cumsum(e[::-1], axis=0)[::-1]
        e = np.cumsum(e, axis=1)
        out[:, start:start + block] = e[i, j]
    return out


def smoothness(n: int) -> Any:
    """Return the sparse first-difference operator ``L`` of the smoothness penalty."""
    from scipy import sparse
    a, b = [], []
    for i in range(n):
        for j in range(i):
            if j + 1 < i:
                a.append(_tri(i, j))
                b.append(_tri(i, j + 1))
            if i + 1 < n:
                a.append(_tri(i, j))
                b.append(_tri(i + 1, j))
        if i + 1 < n:
            a.append(_tri(i, i))
            b.append(_tri(i + 1, i + 1))
    rows = np.arange(len(a))
    return sparse.csr_matrix((np.r_[np.ones(len(a)), -np.ones(len(a))],
                              (np.r_[rows, rows], np.r_[a, b])),
                             shape=(len(a), n * (n + 1) // 2))


def unexcited_fraction(x: ArrayLike, n: int) -> float:
    """
    Share of the plane's area (``alpha >= beta``) whose cell-centre relays never toggle.

    A relay ``(beta, alpha)`` toggles when the input reaches ``alpha`` and later
    ``beta``, or ``beta`` and later ``alpha``; ``x`` is the normalized input of
    the samples fitted.
    """
    x = np.asarray(x, dtype=float)
    c = density.centers(n)
    run_max, run_min = np.maximum.accumulate(x), np.minimum.accumulate(x)
    suffix_min = np.minimum.accumulate(x[::-1])[::-1]
    suffix_max = np.maximum.accumulate(x[::-1])[::-1]
    first_up = np.searchsorted(run_max, c, side='left')           # first x >= c_i
    first_down = np.searchsorted(-run_min, -c, side='left')       # first x <= c_j
    beta_min = np.where(first_up < len(x), suffix_min[np.minimum(first_up, len(x) - 1)],
                        np.inf)
    alpha_max = np.where(first_down < len(x),
                         suffix_max[np.minimum(first_down, len(x) - 1)], -np.inf)
    i, j = np.tril_indices(n)
    excited = (beta_min[i] <= c[j]) | (alpha_max[j] >= c[i])
    area = np.where(i == j, 0.5, 1.0)
    return float(area[~excited].sum() / area.sum())


def memory_start(u: ArrayLike) -> int:
    """
    Return the first sample after the input has reached both its extremes.

    Before it the memory depends on the unknown initial state; from it on only on
    the data (the extremes wipe it out).  An extreme counts as reached within one
    sample step of it (at most 2 % of the range): sampling rarely hits an extreme
    twice alike.
    """
    u = np.asarray(u, dtype=float)
    tol = min(float(np.max(np.abs(np.diff(u)))), 0.02 * float(u.max() - u.min()))
    return int(max(np.argmax(u >= u.max() - tol), np.argmax(u <= u.min() + tol)))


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


def reversible_columns(x: ArrayLike, pieces: int) -> NDArray[np.floating]:
    """Return ``phi[k, j]``, the part of piece j (of ``pieces`` on [-1, 1]) below ``x_k``."""
    e = density.edges(pieces)
    return np.clip((np.asarray(x, float)[:, None] - e[None, :-1]) * (0.5 * pieces), 0.0, 1.0)


def reversible_smoothness(pieces: int) -> NDArray[np.floating]:
    """Return the first differences ``(pieces - 1) x pieces`` of the reversible increments."""
    return np.eye(pieces - 1, pieces, 1) - np.eye(pieces - 1, pieces)


@dataclass
class _Normal:
    """Normal equations of a block of samples, unknowns ``[v (cells); r (pieces)]``."""

    H: np.ndarray
    b: np.ndarray
    s: np.ndarray
    count: int
    total: float

    def __add__(self, other):
        return _Normal(self.H + other.H, self.b + other.b, self.s + other.s,
                       self.count + other.count, self.total + other.total)

    def __sub__(self, other):
        return _Normal(self.H - other.H, self.b - other.b, self.s - other.s,
                       self.count - other.count, self.total - other.total)


def _normal(des, phi, y, lo, hi):
    """Return the :class:`_Normal` of samples ``lo:hi`` of the design and reversible columns."""
    from scipy import sparse
    n = des.n
    S, Q = des.rows(lo, hi)
    yb, pb = y[lo:hi], phi[lo:hi]
    counts = np.asarray(S.sum(axis=0)).ravel()
    SQ = (S.T @ Q).tocsr()
    P = des.P
    K = (P.T @ sparse.diags(counts) @ P + P.T @ SQ + SQ.T @ P + Q.T @ Q).toarray()
    Hvv = _cumulate_t(_cumulate_t(K, n).T.copy(), n)
    del K
    Hvr = _cumulate_t(np.asarray(P.T @ (S.T @ pb) + Q.T @ pb), n)
    cells = len(Hvv)
    H = np.empty((cells + pb.shape[1],) * 2)
    H[:cells, :cells], H[:cells, cells:], H[cells:, :cells] = Hvv, Hvr, Hvr.T
    H[cells:, cells:] = pb.T @ pb
    ones = np.ones(hi - lo)
    b = np.r_[_cumulate_t((P.T @ (S.T @ yb) + Q.T @ yb)[:, None], n)[:, 0], pb.T @ yb]
    s = np.r_[_cumulate_t((P.T @ counts + Q.T @ ones)[:, None], n)[:, 0], pb.sum(axis=0)]
    return _Normal(H, b, s, hi - lo, float(yb.sum()))


#: Meshes tried by default (those the data excite), scored on held-out data.
MESHES = (5, 10, 20, 30, 40)
#: Larger meshes search their penalties on half the mesh, then walk from there (:func:`_search`).
LARGE_MESH = max(MESHES)
#: Smoothness weights of the reversible increments tried (relative, see LAMBDA_GRID);
#: None: a linear reversible part (one increment on every piece).
REVERSIBLE_GRID = (None, 1e-4, 1e-2, 1.0)
#: Folds of the k-fold validation (held-out ends shorter than CV_SAMPLES, or none).
FOLDS = 5
#: Contiguous blocks per fold, interleaved along the record.
BLOCKS_PER_FOLD = 2
#: Shortest held-out part (samples) that scores the candidates alone; else k-fold blocks.
CV_SAMPLES = 200


class _Problem:
    """
    The least-squares problem of one mesh: normal equations per block, penalties.

    ``solve(train, rel, rev)`` returns the parameters ``(v, r, offset)`` fitted
    to the blocks ``train`` with the smoothness weight ``rel`` (relative) and the
    reversible variant ``rev`` (None: linear, else the relative weight of its
    smoothness penalty).
    """

    def __init__(self, des, phi, y, blocks, fixed):
        self.des, self.phi, self.y, self.fixed = des, phi, y, fixed
        self.cells, self.pieces = des.n * (des.n + 1) // 2, phi.shape[1]
        self.ranges, self.blocks = blocks, {}
        L = smoothness(des.n)
        LtL = (L.T @ L).tocoo()      # sparse: added where it is nonzero
        LtL.sum_duplicates()
        self.LtL = (LtL.row * (self.cells + self.pieces) + LtL.col, LtL.data,
                    float(LtL.diagonal().sum()))
        Lr = reversible_smoothness(self.pieces)
        self.LrtLr = Lr.T @ Lr
        self.warm, self.coarse, self.fits = {}, {}, {}

    def _normal(self, train):
        """Return the summed normal equations of the blocks ``train`` (or all less the rest)."""
        train = tuple(train)
        if train not in self.blocks:
            every = tuple(range(len(self.ranges)))
            rest = [i for i in every if i not in train]
            for i in train if len(train) <= len(rest) else every:
                if (i,) not in self.blocks:
                    self.blocks[(i,)] = _normal(self.des, self.phi, self.y, *self.ranges[i])
            if len(train) <= len(rest):
                self.blocks[train] = sum((self.blocks[(i,)] for i in train[1:]),
                                         self.blocks[train[:1]])
            else:
                if every not in self.blocks:
                    self.blocks[every] = sum((self.blocks[(i,)] for i in every[1:]),
                                             self.blocks[(0,)])
                self.blocks[train] = sum((self.blocks[(i,)] for i in rest[1:]),
                                         self.blocks[every] - self.blocks[(rest[0],)]) \
                    if rest else self.blocks[every]
        return self.blocks[train]

    def system(self, train, rel, rev):
        """Return ``(A, b, normal, penalty)`` of the penalized problem (unknowns solved)."""
        eq = self._normal(train)
        H, b = eq.H.copy(), eq.b.copy()
        c = self.cells
        if self.fixed is None:
            H -= np.outer(eq.s, eq.s) / eq.count
            b -= eq.s * (eq.total / eq.count)
        else:
            b -= eq.s * self.fixed[0]
        trace = np.trace(H[:c, :c])
        if not trace > 0.0:
            raise IdentificationError('singular fit: the output does not depend on the '
                                      'input (no cell is switched by the data)')
        at, values, norm = self.LtL
        penalty = rel * trace / max(norm, 1e-300)
        H.ravel()[at] += penalty * values
        if rev is None:      # r = 1 z: one unknown
            Hz = np.empty((c + 1, c + 1))
            Hz[:c, :c] = H[:c, :c]
            Hz[:c, c] = Hz[c, :c] = H[:c, c:].sum(axis=1)
            Hz[c, c] = H[c:, c:].sum()
            H, b = Hz, np.r_[b[:c], b[c:].sum()]
        else:
            rr = H[c:, c:]
            scale = max(np.trace(rr), 1e-300) / max(np.trace(self.LrtLr), 1e-300)
            rr += (rev * scale) * self.LrtLr
        if self.fixed is not None:  # total weight y_max - y_min by a heavy penalty row
            ones = np.ones(len(b))
            if rev is None:
                ones[c] = self.pieces
            mu = 1e6 * np.trace(H) / len(b)
            H += mu * np.outer(ones, ones)
            b = b + mu * (self.fixed[1] - self.fixed[0]) * ones
        H[np.diag_indices_from(H)] += 1e-12 * np.trace(H) / len(b)
        return H, b, eq, penalty

    def _start(self, train, linear, rel):
        """
        Return the free set a solve starts from, None for none yet.

        That of the nearest penalty solved, on these blocks if any, of the same
        variant if any (else the other's cells with every piece of ``R`` free);
        without one, that of the smaller mesh's (:meth:`refine`).
        """
        def distance(other):
            return abs(math.log10(max(other, 1e-9)) - math.log10(max(rel, 1e-9)))
        for sets in (self.warm, self.coarse):
            if sets:
                key = min(sets, key=lambda k: (k[0] != train, k[1] != linear))
                done = sets[key]
                free = done[min(done, key=distance)]
                if key[1] == linear:
                    return free
                return np.r_[free[:self.cells], np.ones(1 if linear else self.pieces, bool)]
        return None

    def solve(self, train, rel, rev):
        """Return ``(v, r, offset)`` of the NNLS fit (warm-started, each fit computed once)."""
        key = (tuple(train), rel, rev)
        if key not in self.fits:
            A, b, eq, penalty = self.system(train, rel, rev)
            theta, free = nnls_gram(A, b, self._start(key[0], rev is None, rel))
            self.warm.setdefault((key[0], rev is None), {})[rel] = free
            v = theta[:self.cells]
            r = (np.full(self.pieces, theta[-1]) if rev is None else theta[self.cells:])
            offset = self.fixed[0] if self.fixed else \
                (eq.total - eq.s @ np.r_[v, r]) / eq.count
            self.fits[key] = (v, r, offset), penalty
        params, self.penalty = self.fits[key]
        return params

    def refine(self, coarse):
        """Start the solves from the free sets of ``coarse``, a problem on a smaller mesh."""
        n, m = self.des.n, coarse.des.n
        i, j = np.tril_indices(n)
        parent = _tri(i * m // n, j * m // n)
        pieces = coarse.cells + np.arange(self.pieces) * coarse.pieces // self.pieces
        for (train, linear), done in coarse.warm.items():
            self.coarse[train, linear] = {
                rel: np.r_[free[parent], free[-1:] if linear else free[pieces]]
                for rel, free in done.items()}

    def predict(self, params, lo, hi):
        """Return the model output of samples ``lo:hi``."""
        v, r, offset = params
        return offset + self.des.predict(cumulate(v, self.des.n), lo, hi) + \
            self.phi[lo:hi] @ r


@dataclass
class Fit:
    """
    An identified Preisach model and how well it fits.

    ``weights`` follow :mod:`.density`; ``reversible`` the pieces of the
    reversible part (:func:`~preisach_ff.core.preisach.check_reversible`, None
    for none); ``prediction`` is the model output for the samples from
    ``start`` on (``split`` ends the training part).
    """

    weights: np.ndarray
    reversible: object
    mesh: int
    mode: str
    input_range: tuple
    output_range: tuple
    regularization: float
    start: int
    split: int
    prediction: np.ndarray
    metrics: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _range(values, given, what):
    if given is not None:
        lo, hi = (float(v) for v in given)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise IdentificationError(f'{what} must be two finite numbers with min < max, '
                                      f'got {given!r}')
        return (lo, hi), f'{what} [{lo:g}, {hi:g}] as given'
    lo, hi = float(np.min(values)), float(np.max(values))
    return (lo, hi), None


def _rms(e):
    return float(np.sqrt(np.mean(e * e))) if len(e) else None


def _max(e):
    return float(np.max(np.abs(e))) if len(e) else None


def _baseline(u, y, start, split):
    """Return the errors of the straight line fitted to ``start:split``, on ``start:``."""
    line = np.polyfit(u[start:split], y[start:split], 1)
    return y[start:] - np.polyval(line, u[start:])


def _blocks(start, split, end):
    """
    Return ``(blocks, folds, how)``: the sample blocks and the (train, score) pairs.

    A held-out end of at least :data:`CV_SAMPLES` samples scores alone.  Else the
    fitted part is cut into ``FOLDS * BLOCKS_PER_FOLD`` contiguous blocks and
    fold i scores blocks ``i, i + FOLDS, ...`` with the fit to the others (the
    memory path is known everywhere, so a block continues it).
    """
    if end - split >= CV_SAMPLES:
        return [(start, split), (split, end)], [([0], [1])], 'holdout'
    count = FOLDS * BLOCKS_PER_FOLD
    edges = np.linspace(start, split, count + 1).round().astype(int)
    blocks = list(zip(edges[:-1].tolist(), edges[1:].tolist()))
    folds = [([j for j in range(count) if j % FOLDS != i], list(range(i, count, FOLDS)))
             for i in range(FOLDS)]
    return blocks, folds, f'{FOLDS}-fold, {count} interleaved blocks of the fitted part'


def _score(problem, blocks, folds, rel, rev):
    """Return the RMS over the scoring blocks of the fits to the training blocks."""
    err = []
    for train, test in folds:
        params = problem.solve(train, rel, rev)
        for i in test:
            lo, hi = blocks[i]
            err.append(problem.y[lo:hi] - problem.predict(params, lo, hi))
    return _rms(np.concatenate(err))


def _search(problem, blocks, folds, tried, near=None):
    """
    Return ``(score, rel, rev)`` of the best penalty pair of one mesh.

    The hysteresis penalty over :data:`LAMBDA_GRID`, largest first, with a linear
    reversible part, until the score has risen twice in a row; then the
    reversible variants of :data:`REVERSIBLE_GRID` at the best of it, and with a
    piecewise one the hysteresis penalties next to it.  Given ``near`` (the best
    ``(rel, rev)`` of a smaller mesh), a walk instead: from the grid's penalty
    nearest to it, with its reversible variant, to both neighbours and on in
    the direction that lowers the score until it does not; then the other
    reversible variants at the best of it.  Every candidate goes into ``tried``.
    """
    best, rises = None, 0

    def attempt(rel, rev):
        nonlocal best
        score = _score(problem, blocks, folds, rel, rev)
        tried.append({'mesh': problem.des.n, 'regularization_relative': rel,
                      'reversible': 'linear' if rev is None else rev,
                      'validation_rms': score})
        better = best is None or score < best[0]
        if better:
            best = (score, rel, rev)
        return better

    if near is not None:
        grid = sorted(LAMBDA_GRID, reverse=True)
        here = int(np.argmin(np.abs(np.array(grid) - near[0])))
        attempt(grid[here], near[1])
        for step in (-1, 1):
            k = here + step
            while 0 <= k < len(grid) and attempt(grid[k], near[1]):
                k += step
        for rev in REVERSIBLE_GRID:
            if rev != near[1]:
                attempt(best[1], rev)
        return best
    for rel in sorted(LAMBDA_GRID, reverse=True):
        rises = 0 if attempt(rel, None) else rises + 1
        if rises == 2:
            break
    for rev in REVERSIBLE_GRID[1:]:
        attempt(best[1], rev)
    if best[2] is not None:     # the hysteresis penalty's neighbours with that variant
        rel, rev = best[1], best[2]
        for near in (rel * 10.0, rel * 0.1):
            if 0.0 < near <= max(LAMBDA_GRID):
                attempt(near, rev)
    return best


def identify(u: ArrayLike, y: ArrayLike, mesh: int | None = None, mode: str = 'continuous',
             holdout: float = 0.2, input_range: Sequence[float] | None = None,
             output_range: Sequence[float] | None = None, leave_out_start: bool = True,
             progress: Callable[..., Iterable[Any]] | None = None) -> Fit:
    """
    Fit a Preisach model with a reversible part, ``y = H[u] + R(u)``, to samples in order.

    The mesh, the smoothness weight and the reversible variant (linear, or
    piecewise on the mesh with its own smoothness weight) are those whose
    non-negative fit has the lowest RMS on samples it was not fitted to: the
    held-out end (fit: the part before it) when it has at least
    :data:`CV_SAMPLES` samples, else :data:`FOLDS` folds of interleaved blocks
    of the fitted part (fit: the other blocks; so also with ``holdout=0``).
    The model returned is then fitted to the whole fitted part.  With the
    held-out end scoring, ``metrics['validation_rms']`` is the chosen
    candidate's own score (the end chose it: an optimistic error); with the
    k-fold blocks the held-out end, if any, took no part in the choice.
    ``metrics['search']`` lists every candidate, ``metrics['selection']`` says
    which scoring chose.  The
    solves run on one BLAS thread (many factorizations of a few hundred
    unknowns gain nothing from more, and lose much to threads waiting for a
    shared core).

    Parameters
    ----------
    u, y : array_like
        Input (command) and measured output, one sample each, finite.
    mesh : int, optional
        Identification mesh ``M``; default the best of :data:`MESHES` on held-out
        data.  Above :data:`LARGE_MESH` the penalties are searched on half the mesh
        first (:func:`_search`).
    mode : {'continuous', 'discrete'}
        Model to fit (see :mod:`.preisach`).
    holdout : float
        Fraction of the samples at the end kept for validation (``0 <= F < 1``);
        the validation continues the memory of the training part.
    input_range, output_range : (float, float), optional
        Fixed ranges; default the input's extremes and the fitted saturation
        outputs.
    leave_out_start : bool
        Leave out the samples before the input first reaches both its extremes
        (the unknown initial memory is wiped there).
    progress : callable, optional
        ``progress(iterable, total)`` wraps the loop over the candidate meshes.

    Raises
    ------
    IdentificationError
        Too few samples, an input that never reverses, an input range that
        leaves more than :data:`MAX_UNEXCITED` of the plane unswitched, a
        singular fit.

    """
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api='blas'):
        return _identify(u, y, mesh, mode, holdout, input_range, output_range,
                         leave_out_start, progress)


def _identify(u, y, mesh, mode, holdout, input_range, output_range, leave_out_start,
              progress):
    """Run :func:`identify` (its arguments, in order)."""
    started = time.perf_counter()
    u, y = np.asarray(u, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    notes = []
    if len(u) != len(y):
        raise IdentificationError(f'{len(u)} inputs but {len(y)} outputs')
    if len(u) < MIN_SAMPLES:
        raise IdentificationError(f'too few samples: {len(u)} (at least {MIN_SAMPLES})')
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise IdentificationError('samples must be finite (drop NaN/Inf rows first)')
    if mode not in MODES:
        raise IdentificationError(f'mode must be one of {MODES}, got {mode!r}')
    if not 0.0 <= holdout < 1.0:
        raise IdentificationError(f'holdout must be in [0, 1), got {holdout!r}')
    d = np.diff(u)
    d = d[d != 0.0]
    if len(d) == 0 or np.all(d > 0) or np.all(d < 0):
        raise IdentificationError(f'the input never reverses (it runs from {u[0]:g} to '
                                  f'{u[-1]:g}): the hysteresis is not excited')
    (u_lo, u_hi), why = _range(u, input_range, 'input range')
    notes.append(why or f'input range [{u_lo:g}, {u_hi:g}]: the extremes of the input '
                 '(the model saturates there)')
    x = np.clip((2.0 * u - (u_lo + u_hi)) / (u_hi - u_lo), -1.0, 1.0)
    start = 0
    if leave_out_start:
        start = memory_start(u)
        notes.append(f'left out the first {start} samples: before the input first reaches '
                     'both its extremes the initial memory is unknown (it is wiped there)')
    split = start + int(round((len(u) - start) * (1.0 - holdout)))
    fit_count = split - start
    if fit_count < max(MIN_SAMPLES, 2 * FOLDS * BLOCKS_PER_FOLD):
        raise IdentificationError(f'too few samples: {fit_count} to fit after leaving out '
                                  f'{start} and holding out {len(u) - split} (at least '
                                  f'{MIN_SAMPLES})')
    fixed = None
    if output_range is not None:
        fixed, why = _range(y, output_range, 'output range')
        notes.append(why)
    if mesh is not None and (isinstance(mesh, bool) or int(mesh) != mesh or mesh < 1):
        raise IdentificationError(f'mesh must be a positive integer, got {mesh}')
    meshes = MESHES if mesh is None else (int(mesh),)
    excited = {}
    for m in meshes:
        excited[m] = unexcited_fraction(x[start:split], m)
    usable = [m for m in meshes if excited[m] <= MAX_UNEXCITED]
    if not usable:
        m = meshes[0]
        raise IdentificationError(
            f'unexcited_fraction {excited[m]:.2f}: the input [{u[start:split].min():g}, '
            f'{u[start:split].max():g}] never switches most of the plane of input range '
            f'[{u_lo:g}, {u_hi:g}] (at most {MAX_UNEXCITED:g}); narrow --input-range')
    blocks, folds, how = _blocks(start, split, len(u))
    tried, best, previous = [], None, None
    for m in (usable if progress is None else progress(usable, len(usable))):
        problem = _Problem(design(x, m, mode), reversible_columns(x, m), y, blocks, fixed)
        near = None
        if m > LARGE_MESH:
            previous = _Problem(design(x, m // 2, mode), reversible_columns(x, m // 2), y,
                                blocks, fixed)
            near = _search(previous, blocks, folds, tried)[1:]
            notes.append(f'mesh {m}: the penalties searched on mesh {m // 2}, then their '
                         f'neighbours on mesh {m} (metrics search)')
        if previous is not None:     # and let go of its normal equations
            problem.refine(previous)
            previous = None
        score, rel, rev = _search(problem, blocks, folds, tried, near)
        if best is None or score < best[0]:
            best = (score, m, rel, rev, problem)
        previous = problem
    _, mesh, rel, rev, problem = best
    if len(meshes) > 1:
        notes.append(f'mesh {mesh} of {", ".join(map(str, usable))}: the lowest RMS on '
                     f'{how} (metrics search)')
    unexcited = excited[mesh]
    if unexcited > 0.05:
        notes.append(f'warning: unexcited_fraction {unexcited:.2f}: those cells keep the '
                     'smoothness prior')
    train = [i for i, (lo, hi) in enumerate(blocks) if hi <= split]
    v, r, offset = problem.solve(train, rel, rev)
    hyst, rev_total = float(v.sum()), float(r.sum())
    total = hyst + rev_total
    if not hyst > 0.0:
        raise IdentificationError(
            'the fit found no hysteresis: the actuator is a straight line' if total > 0.0
            else 'singular fit: every weight is zero (does the output fall as the input '
            'rises? then swap the output sign)')
    weights = _embed(v / hyst, mesh)
    reversible = None
    if rev_total > 0.0:
        reversible = r / total if rev is not None else np.array([rev_total / total])
    prediction = problem.predict((v, r, offset), start, len(u))
    e_fit, e_val = y[start:split] - prediction[:fit_count], y[split:] - prediction[fit_count:]
    e_line = _baseline(u, y, start, split)
    e_line = e_line[fit_count:] if len(e_val) else e_line
    out_range = fixed or (float(offset), float(offset + total))
    metrics = {
        'samples_fit': int(fit_count), 'samples_validation': int(len(u) - split),
        'samples_left_out': int(start), 'mesh': mesh, 'mode': mode,
        'regularization': float(problem.penalty),
        'regularization_relative': float(rel),
        'reversible': 'linear' if rev is None else 'piecewise',
        'reversible_regularization_relative': None if rev is None else float(rev),
        'reversible_share': rev_total / total,
        'fit_rms': _rms(e_fit), 'fit_max_abs': _max(e_fit),
        'validation_rms': _rms(e_val), 'validation_max_abs': _max(e_val),
        'baseline_rms': _rms(e_line), 'baseline_max_abs': _max(e_line),
        'selection': how, 'search': tried,
        'input_range': [u_lo, u_hi], 'output_range': list(out_range),
        'unexcited_fraction': unexcited, 'wall_time_s': time.perf_counter() - started,
    }
    judged = metrics['validation_rms'] if len(e_val) else metrics['fit_rms']
    if not judged < metrics['baseline_rms']:
        notes.append(f'warning: the model does not beat a straight line (rms {judged:.3e}, '
                     f'the line {metrics["baseline_rms"]:.3e}): the data may not show '
                     'hysteresis, or need another --mesh or --mode')
    return Fit(weights, reversible, mesh, mode, (u_lo, u_hi), out_range,
               metrics['regularization'], start, split, prediction, metrics, notes)
