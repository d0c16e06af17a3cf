"""
The design of a fit: the memory walk of the input and each sample's row (ROS-free).

Once the memory path of the input is known, the output of the model is linear
in its weights (see :mod:`preisach_ff.core.identification`).  The switched
area ``P+`` of a sample is a signed sum of Everett functions
``E(alpha, beta)`` over its stack of reversal points (eqs. (4)-(6)), and each
Everett function is a combination of at most eight nodes of the cumulative
table ``g`` (the Everett function on the mesh nodes), so a sample's design row
is sparse in ``g``.  Rows are stored as the stack prefix shared by a run of
samples plus the running branch term (:class:`Design`); ``g = C v``
(:func:`cumulate`) maps them onto the cell weights ``v``.

The walk (``_walk``) and the Everett terms (``_everett_terms``) are
the same rules as :func:`preisach_ff.core.kernels.step` and
``kernels._cells``, written twice on purpose: the kernels evaluate one
sample's output from a table of numbers (compiled, scalar, on the 1 kHz path),
here the whole record's rows are built as coefficients of the unknown table
(vectorized numpy, no table yet).  ``test/test_identify.py``
(``test_design_rows_reproduce_the_model_output``) holds the two equal on random
input paths, continuous and discrete, with relay ties.
"""

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import density
from ..options import MODES

__all__ = ['IdentificationError', 'Design', 'design', 'embed', 'cumulate', 'smoothness',
           'unexcited_fraction', 'memory_start', 'reversible_columns', 'reversible_smoothness']


class IdentificationError(ValueError):
    """Data that cannot be fitted: one line saying why."""


def _tri(i, j):
    """Flat index of lower-triangle cell ``(i, j)``, ``i >= j``."""
    return i * (i + 1) // 2 + j


def _walk(x, wipes=()):
    """
    Walk the reversal-point memory of a normalized input path (wiping-out property).

    The memory starts at negative saturation; before each sample of ``wipes`` it
    is wiped, to the saturation nearer that sample (as if the input reached it
    first: a run that starts from saturation).  Returns ``(segments, owner, hi, lo,
    sign)``: the distinct stacks (tuples of reversal inputs, oldest first), the
    stack index of each sample, and each sample's running branch term
    ``sign * E(hi, lo)`` (``+E(u, origin)`` rising, ``-E(origin, u)`` falling).
    """
    count = len(x)
    owner = np.empty(count, dtype=np.int64)
    hi, lo, sign = np.empty(count), np.empty(count), np.empty(count)
    segments = []
    stack, u, rising, changed = [-1.0], -1.0, True, True
    wiped = set(int(k) for k in wipes)
    for k, xk in enumerate(x.tolist()):
        if k in wiped:
            u = 1.0 if xk >= 0.0 else -1.0
            stack, rising, changed = [u], u < 0.0, True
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
        return self.rows_at(slice(lo, hi))

    def rows_at(self, index: slice | NDArray[np.int64]) -> tuple[Any, Any]:
        """Return ``(S, Q)`` of the samples ``index`` (a slice or an index array)."""
        from scipy import sparse
        owner = self.owner[index]
        count = len(owner)
        S = sparse.csr_matrix((np.ones(count), (np.arange(count), owner)),
                              shape=(count, self.stacks))
        return S, self.Q[index]

    def predict(self, g: NDArray[np.floating], lo: int, hi: int) -> NDArray[np.floating]:
        """Return ``sum_c v_c f_c`` of samples ``lo:hi`` for node values ``g = C v``."""
        S, Q = self.rows(lo, hi)
        return S @ (self.P @ g) + Q @ g


def design(x: ArrayLike, n: int, mode: str = 'continuous', wipes: Any = ()) -> Design:
    """
    Build the sparse design of a normalized input path ``x`` on mesh ``n``.

    Row ``k`` times the node values ``g = C v`` (:func:`cumulate`) is the weight
    of ``P+`` at sample ``k``, ``sum_c v_c f_c``, with the memory starting at
    negative saturation and wiped before the samples ``wipes`` (``_walk``).
    """
    from scipy import sparse
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    x = np.clip(np.asarray(x, dtype=float), -1.0, 1.0)
    segments, owner, hi, lo, sign = _walk(x, wipes)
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


def embed(flat: ArrayLike, n: int) -> NDArray[np.float64]:
    """
    Scatter triangle vectors (first axis) into ``n x n`` arrays (zeros above).

    The inverse of ``w[np.tril_indices(n)]``: a fit's flat cell weights become the
    ``weights[i, j]`` of :mod:`preisach_ff.core.density`.
    """
    flat = np.asarray(flat)
    i, j = np.tril_indices(n)
    out = np.zeros((n, n) + flat.shape[1:])
    out[i, j] = flat
    return out


def cumulate(v: ArrayLike, n: int) -> NDArray[np.floating]:
    """Return ``g = C v``: ``g[hi][lo] = sum of v[i, j] over lo <= j <= i < hi`` (flat)."""
    w = embed(np.asarray(v, dtype=float), n)
    g = np.cumsum(np.cumsum(w[:, ::-1], axis=1)[:, ::-1], axis=0)
    return g[np.tril_indices(n)]


def _cumulate_t(d, n, block=256):
    """Return ``C^T d`` for the columns of a (triangle x k) array, in column blocks."""
    i, j = np.tril_indices(n)
    out = np.empty_like(d)
    for start in range(0, d.shape[1], block):
        e = embed(d[:, start:start + block], n)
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


def reversible_columns(x: ArrayLike, pieces: int) -> NDArray[np.floating]:
    """Return ``phi[k, j]``, the part of piece j (of ``pieces`` on [-1, 1]) below ``x_k``."""
    e = density.edges(pieces)
    return np.clip((np.asarray(x, float)[:, None] - e[None, :-1]) * (0.5 * pieces), 0.0, 1.0)


def reversible_smoothness(pieces: int) -> NDArray[np.floating]:
    """Return the first differences ``(pieces - 1) x pieces`` of the reversible increments."""
    return np.eye(pieces - 1, pieces, 1) - np.eye(pieces - 1, pieces)
