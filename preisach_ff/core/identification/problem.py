"""
The least-squares problem of one mesh: normal equations per block, penalties, warm starts.

The normal equations are accumulated sparsely per block of samples (the rows
of :class:`~.rows.Design`) and mapped onto the weights by the cumulative
sums ``g = C v``; a fit to a set of blocks sums their equations (or subtracts
the others from the total), adds the penalties and solves the non-negative
least squares (:func:`~.nnls.nnls_gram`), warm-started from the free set of the
nearest penalty solved, or of a smaller mesh's (ROS-free).
"""

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from .rows import (Design, IdentificationError, _cumulate_t, _tri, cumulate,
                   reversible_smoothness, smoothness)
from .nnls import nnls_gram

__all__ = ['Problem', 'Params']

Floats = NDArray[np.float64]
#: A fit's parameters ``(v, r, offset)``: cell weights (flat lower triangle, output
#: units), increments of ``R`` over the mesh's pieces, the output at negative saturation.
Params = tuple[Floats, Floats, float]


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


def _normal(des, phi, y, lo, hi, rows=None):
    """
    Return the :class:`_Normal` of samples ``lo:hi`` of the design and reversible columns.

    ``rows``: those samples instead (an index array), e.g. a path's measured ones.
    """
    from scipy import sparse
    n = des.n
    index = slice(lo, hi) if rows is None else rows
    S, Q = des.rows_at(index)
    yb, pb = y[index], phi[index]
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
    ones = np.ones(len(yb))
    b = np.r_[_cumulate_t((P.T @ (S.T @ yb) + Q.T @ yb)[:, None], n)[:, 0], pb.T @ yb]
    s = np.r_[_cumulate_t((P.T @ counts + Q.T @ ones)[:, None], n)[:, 0], pb.sum(axis=0)]
    return _Normal(H, b, s, len(yb), float(yb.sum()))


class Problem:
    """
    The least-squares problem of one mesh: normal equations per block, penalties.

    ``solve(train, rel, rev)`` returns the parameters ``(v, r, offset)`` fitted
    to the blocks ``train`` with the smoothness weight ``rel`` (relative) and the
    reversible variant ``rev`` (None: linear, else the relative weight of its
    smoothness penalty).  With an ``anchor`` (a prior's unknowns ``[v0; r0]``,
    :meth:`~.prior.Prior.unknowns`) the penalties pull toward it instead:
    ``rel`` on the cells, ``rev`` on the pieces of ``R`` (never linear).
    ``initial`` is a free set to start the first solve from (a previous fit's).
    """

    def __init__(self, des: Design, phi: Floats, y: Floats, blocks: Sequence[tuple[int, int]],
                 fixed: tuple[float, float] | None, anchor: Floats | None = None,
                 initial: NDArray[np.bool_] | None = None) -> None:
        self.des, self.phi, self.y, self.fixed = des, phi, y, fixed
        self.cells, self.pieces = des.n * (des.n + 1) // 2, phi.shape[1]
        self.ranges = blocks
        self.blocks: dict[tuple[int, ...], _Normal] = {}
        self.anchor, self.initial = anchor, initial
        self.warm: dict[Any, dict[float, NDArray[np.bool_]]] = {}
        self.coarse: dict[Any, dict[float, NDArray[np.bool_]]] = {}
        self.fits: dict[Any, tuple[Params, float]] = {}
        self.free_sets: dict[Any, NDArray[np.bool_]] = {}
        if anchor is not None:
            return
        L = smoothness(des.n)
        LtL = (L.T @ L).tocoo()      # sparse: added where it is nonzero
        LtL.sum_duplicates()
        self.LtL = (LtL.row * (self.cells + self.pieces) + LtL.col, LtL.data,
                    float(LtL.diagonal().sum()))
        Lr = reversible_smoothness(self.pieces)
        self.LrtLr = Lr.T @ Lr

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
                self.blocks[train] = self._summed(train)
            else:
                if every not in self.blocks:
                    self.blocks[every] = self._summed(every)
                self.blocks[train] = (self.blocks[every] - self._summed(rest) if rest
                                      else self.blocks[every])
        return self.blocks[train]

    def _summed(self, indices):
        """Return the sum of the normal equations of the single blocks ``indices``."""
        first, *others = indices
        return sum((self.blocks[(i,)] for i in others), self.blocks[(first,)])

    def system(self, train: Sequence[int], rel: float,
               rev: float | None) -> tuple[Floats, Floats, Any, float]:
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
        if self.anchor is not None:     # toward the prior, each part by its own scale
            if rev is None:
                raise ValueError('a fit toward a prior has a piecewise reversible part')
            mus = []
            for part, weight in ((slice(0, c), rel), (slice(c, None), rev)):
                block = H[part, part]     # a view: its diagonal is H's
                size = block.shape[0]
                mus.append(weight * (np.trace(block) / size if np.trace(block) > 0.0 else 1.0))
                block[np.diag_indices(size)] += mus[-1]
                b[part] += mus[-1] * self.anchor[part]
            penalty = mus[0]
        elif not trace > 0.0:
            raise IdentificationError('singular fit: the output does not depend on the '
                                      'input (no cell is switched by the data)')
        else:
            at, values, norm = self.LtL
            penalty = rel * trace / max(norm, 1e-300)
            H.ravel()[at] += penalty * values
        if rev is None:      # r = 1 z: one unknown
            Hz = np.empty((c + 1, c + 1))
            Hz[:c, :c] = H[:c, :c]
            Hz[:c, c] = Hz[c, :c] = H[:c, c:].sum(axis=1)
            Hz[c, c] = H[c:, c:].sum()
            H, b = Hz, np.r_[b[:c], b[c:].sum()]
        elif self.anchor is None:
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
        without one, that of the smaller mesh's (:meth:`refine`), else ``initial``.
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
        return self.initial

    def solve(self, train: Sequence[int], rel: float, rev: float | None) -> Params:
        """Return ``(v, r, offset)`` of the NNLS fit (warm-started, each fit computed once)."""
        key = (tuple(train), rel, rev)
        if key not in self.fits:
            A, b, eq, penalty = self.system(train, rel, rev)
            theta, free = nnls_gram(A, b, self._start(key[0], rev is None, rel))
            self.warm.setdefault((key[0], rev is None), {})[rel] = free
            self.free_sets[key] = free
            v = np.asarray(theta[:self.cells], dtype=np.float64)
            r = np.asarray(np.full(self.pieces, theta[-1]) if rev is None
                           else theta[self.cells:], dtype=np.float64)
            offset = float(self.fixed[0] if self.fixed else
                           (eq.total - eq.s @ np.r_[v, r]) / eq.count)
            self.fits[key] = (v, r, offset), penalty
        params, self.penalty = self.fits[key]
        return params

    def refine(self, coarse: 'Problem') -> None:
        """Start the solves from the free sets of ``coarse``, a problem on a smaller mesh."""
        n, m = self.des.n, coarse.des.n
        i, j = np.tril_indices(n)
        parent = _tri(i * m // n, j * m // n)
        pieces = coarse.cells + np.arange(self.pieces) * coarse.pieces // self.pieces
        for (train, linear), done in coarse.warm.items():
            self.coarse[train, linear] = {
                rel: np.r_[free[parent], free[-1:] if linear else free[pieces]]
                for rel, free in done.items()}

    def predict(self, params: Params, lo: int, hi: int) -> Floats:
        """Return the model output of samples ``lo:hi``."""
        v, r, offset = params
        return np.asarray(offset + self.des.predict(cumulate(v, self.des.n), lo, hi)
                          + self.phi[lo:hi] @ r, dtype=np.float64)
