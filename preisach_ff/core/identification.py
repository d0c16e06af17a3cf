"""
Identification of a Preisach density from measured input/output data (ROS-free).

Once the memory path of the input is known, the output of the Preisach model of
eq. (3) is linear in its weights:

    y(t) = y_min + sum_c v_c f_c(t),    v_c = (y_max - y_min) w_c >= 0,

where ``f_c`` is the switched-up fraction of mesh cell ``c`` (the relay state in
``discrete`` mode, the share of the cell's part of ``alpha >= beta`` in ``P+`` in
``continuous`` mode).  The weights are the non-negative least-squares fit of the
measured output, with the output offset ``y_min`` free and a smoothness penalty
``lambda |L v|^2`` on neighbouring cells (off-diagonal cells with their
off-diagonal neighbours, the diagonal cells -- the reversible part -- along the
diagonal), ``lambda`` chosen on the held-out end of the record.

Memory stays bounded: the switched area ``P+`` of a sample is a signed sum of
Everett functions ``E(alpha, beta)`` over its stack of reversal points
(eqs. (4)-(6)), and each Everett function is a combination of at most eight
nodes of the cumulative table ``g`` (the Everett function on the mesh nodes),
so a sample's design row is sparse in ``g``.  Rows are stored as the stack
prefix shared by a run of samples plus the running branch term; the normal
equations are accumulated sparsely and mapped onto the weights by the
cumulative sums ``g = C v``.  The weights are the scipy NNLS solution
(Lawson-Hanson) of the Cholesky factor of the normal equations.

The saved weights follow :mod:`.density`: ``weights[i, j]`` for
``alpha = c_i >= beta = c_j``, normalized to sum to one; the input range maps
onto ``[-1, 1]`` and the output range is ``[y_min, y_min + sum v]`` (the outputs
at negative and positive saturation).
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import density
from .preisach import MODES

__all__ = ['IdentificationError', 'Fit', 'identify', 'design', 'default_mesh', 'memory_start',
           'unexcited_fraction', 'MIN_SAMPLES', 'MAX_UNEXCITED', 'MAX_DEFAULT_MESH']

#: Fewest samples a fit takes (training part, after the left-out start).
MIN_SAMPLES = 20
#: Largest share of the plane the data may leave unswitched before the fit is refused.
MAX_UNEXCITED = 0.5
#: Largest mesh chosen by default (the NNLS costs O(M^6); pass --mesh for more).
MAX_DEFAULT_MESH = 40
#: Penalty weights tried, relative to trace(H) / trace(L^T L) of the normal equations.
LAMBDA_GRID = (0.0,) + tuple(10.0 ** k for k in range(-6, 0))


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
    P: object
    Q: object
    owner: np.ndarray
    stacks: int

    def rows(self, lo, hi):
        """Return ``(S, Q)`` of samples ``lo:hi``: the stack indicator and branch rows."""
        from scipy import sparse
        count = hi - lo
        S = sparse.csr_matrix((np.ones(count), (np.arange(count), self.owner[lo:hi])),
                              shape=(count, self.stacks))
        return S, self.Q[lo:hi]

    def predict(self, g, lo, hi):
        """Return ``sum_c v_c f_c`` of samples ``lo:hi`` for node values ``g = C v``."""
        S, Q = self.rows(lo, hi)
        return S @ (self.P @ g) + Q @ g


def design(x, n, mode='continuous'):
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


def cumulate(v, n):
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


def smoothness(n):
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


def unexcited_fraction(x, n):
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


def memory_start(u):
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


def default_mesh(x, samples):
    """
    Return ``(mesh, reason)``: the mesh the data support.

    At most the number of distinct reversal levels of the input (to 1e-3 of its
    range) less one (the cells between them), at most ``sqrt(samples / 5)``
    (some ten samples per cell of the half-plane) and at most
    :data:`MAX_DEFAULT_MESH`.
    """
    moves = np.flatnonzero(np.diff(x))
    step = np.sign(np.diff(x)[moves])
    turns = moves[1:][step[1:] != step[:-1]]         # samples where the input reverses
    levels = max(len(np.unique(np.round(x[turns] * 500.0))) - 1, 1)
    by_samples = int(math.sqrt(samples / 5.0))
    mesh = max(2, min(levels, by_samples, MAX_DEFAULT_MESH))
    return mesh, (f'{levels} distinct reversal levels, {samples} samples '
                  f'(<= sqrt(samples / 5) = {by_samples}), at most {MAX_DEFAULT_MESH}')


@dataclass
class Fit:
    """
    An identified Preisach model and how well it fits.

    ``weights`` follow :mod:`.density`; ``prediction`` is the model output for
    the samples from ``start`` on (``split`` ends the training part).
    """

    weights: np.ndarray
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


def identify(u, y, mesh=None, mode='continuous', holdout=0.2, input_range=None,
             output_range=None, leave_out_start=True):
    """
    Fit a Preisach model ``y = H[u]`` to samples in time order.

    Parameters
    ----------
    u, y : array_like
        Input (command) and measured output, one sample each, finite.
    mesh : int, optional
        Identification mesh ``M``; default :func:`default_mesh`.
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

    Raises
    ------
    IdentificationError
        Too few samples, an input that never reverses, an input range that
        leaves more than :data:`MAX_UNEXCITED` of the plane unswitched, a
        singular fit.

    """
    from scipy import linalg, optimize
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
    if fit_count < MIN_SAMPLES:
        raise IdentificationError(f'too few samples: {fit_count} to fit after leaving out '
                                  f'{start} and holding out {len(u) - split} (at least '
                                  f'{MIN_SAMPLES})')
    if mesh is None:
        mesh, reason = default_mesh(x[start:split], fit_count)
        notes.append(f'mesh {mesh} from the data: {reason}')
    mesh = int(mesh)
    if mesh < 1:
        raise IdentificationError(f'mesh must be a positive integer, got {mesh}')
    unexcited = unexcited_fraction(x[start:split], mesh)
    if unexcited > MAX_UNEXCITED:
        raise IdentificationError(
            f'unexcited_fraction {unexcited:.2f}: the input [{u[start:split].min():g}, '
            f'{u[start:split].max():g}] never switches most of the plane of input range '
            f'[{u_lo:g}, {u_hi:g}] (at most {MAX_UNEXCITED:g}); narrow --input-range')
    if unexcited > 0.05:
        notes.append(f'warning: unexcited_fraction {unexcited:.2f}: those cells keep the '
                     'smoothness prior')

    des = design(x, mesh, mode)
    S, Q = des.rows(start, split)
    yf = y[start:split]
    counts = np.asarray(S.sum(axis=0)).ravel()
    SQ = (S.T @ Q).tocsr()
    P = des.P
    from scipy import sparse
    K = (P.T @ sparse.diags(counts) @ P + P.T @ SQ + SQ.T @ P + Q.T @ Q).toarray()
    b = _cumulate_t((P.T @ (S.T @ yf) + Q.T @ yf)[:, None], mesh)[:, 0]
    s = _cumulate_t((P.T @ counts + np.asarray(Q.sum(axis=0)).ravel())[:, None], mesh)[:, 0]
    H = _cumulate_t(_cumulate_t(K, mesh).T.copy(), mesh)
    del K
    size = len(b)
    L = smoothness(mesh)
    LtL = (L.T @ L).toarray()
    if output_range is None:
        # Offset free: eliminate it (centring), y_min = (sum y - s.v) / N.
        H -= np.outer(s, s) / fit_count
        b = b - s * (yf.sum() / fit_count)
        fixed = None
    else:
        # Offset y_min fixed, total weight y_max - y_min enforced by a heavy penalty row.
        (y_lo, y_hi), why = _range(y, output_range, 'output range')
        notes.append(why)
        b = b - s * y_lo
        fixed = (y_lo, y_hi)
    scale = np.trace(H) / max(np.trace(LtL), 1e-300)
    if not scale > 0.0:
        raise IdentificationError('singular fit: the output does not depend on the input '
                                  '(no cell is switched by the data)')
    if fixed:
        mu = 1e6 * np.trace(H) / size
        H += mu
        b = b + mu * (fixed[1] - fixed[0])

    def offset_of(v):
        return fixed[0] if fixed else (yf.sum() - s @ v) / fit_count

    def predict(v, lo, hi):
        return offset_of(v) + des.predict(cumulate(v, mesh), lo, hi)

    best = None
    for rel in LAMBDA_GRID:
        try:
            factor = linalg.cho_factor(H + (rel * scale) * LtL, check_finite=False)
        except linalg.LinAlgError:
            continue
        v = linalg.cho_solve(factor, b, check_finite=False)
        if split < len(u):
            score = _rms(y[split:] - predict(v, split, len(u)))
        else:
            score = _rms(yf - predict(v, start, split))
        if best is None or score < best[0]:
            best = (score, rel, factor)
    if best is None:
        raise IdentificationError('singular fit: the normal equations are not positive '
                                  'definite for any penalty weight')
    _, rel, (chol, lower) = best
    R = np.triu(chol) if not lower else np.tril(chol).T
    z = linalg.solve_triangular(R, b, trans='T', check_finite=False)
    v, _ = optimize.nnls(R, z, maxiter=50 * size)
    total = float(v.sum())
    if not total > 0.0:
        raise IdentificationError('singular fit: every weight is zero (does the output fall '
                                  'as the input rises? then swap the output sign)')
    offset = offset_of(v)
    weights = _embed(v / total, mesh)
    prediction = predict(v, start, len(u))
    e_fit, e_val = y[start:split] - prediction[:fit_count], y[split:] - prediction[fit_count:]
    out_range = fixed or (float(offset), float(offset + total))
    metrics = {
        'samples_fit': int(fit_count), 'samples_validation': int(len(u) - split),
        'samples_left_out': int(start), 'mesh': mesh, 'mode': mode,
        'regularization': float(rel * scale), 'regularization_relative': float(rel),
        'fit_rms': _rms(e_fit), 'fit_max_abs': _max(e_fit),
        'validation_rms': _rms(e_val), 'validation_max_abs': _max(e_val),
        'input_range': [u_lo, u_hi], 'output_range': list(out_range),
        'unexcited_fraction': unexcited, 'wall_time_s': time.perf_counter() - started,
    }
    return Fit(weights, mesh, mode, (u_lo, u_hi), out_range, float(rel * scale), start, split,
               prediction, metrics, notes)
