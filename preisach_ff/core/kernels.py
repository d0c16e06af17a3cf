"""
Compiled kernels of the Preisach operator, its branch solver, the compensator and the plant.

These numba functions (compiled once, ``cache=True``) ARE the implementation;
:class:`~preisach_ff.core.preisach.PreisachModel`,
:class:`~preisach_ff.core.compensator.Compensator` and
:class:`~preisach_ff.core.plant.Plant` are views on one row of the arrays
below, and the banks run every channel in one call.  All work is on the
normalized plane ``[-1, 1]`` (section III).

Arrays of a set of channels (``N`` channels, ``D`` distinct densities)
----------------------------------------------------------------------
``G`` : float64 ``(D, m + 1, m + 1)``, read-only
    Everett tables, one per distinct density (``m`` the largest mesh):
    ``G[d, hi, lo]`` is the weight of the cells ``lo <= j <= i < hi`` (eq. (5)
    on mesh cells).  Cell weights, row and column sums are differences of it.
``info`` : int64 ``(N, INFO_COLUMNS)``
    Per channel: table index ``d`` (:data:`INFO_TABLE`), mesh ``n``
    (:data:`INFO_MESH`), continuous mode 0/1 (:data:`INFO_CONTINUOUS`), the
    memory depth, the entries of the stack in use (:data:`INFO_DEPTH`), and the
    pieces ``m`` of the reversible part, 0 for none (:data:`INFO_PIECES`).
``cur`` : float64 ``(N, CUR_COLUMNS)``
    Per channel: input ``x`` (:data:`CUR_X`), output ``Y`` (:data:`CUR_Y`),
    rising 0/1 (:data:`CUR_RISING`) and the unit slope bound ``S``, ``|dY/dx| <=
    S`` (:data:`CUR_SLOPE`).
``stk`` : float64 ``(N, cap, 2)``
    The memory: reversal points ``(x, Y)`` (:data:`STK_X`, :data:`STK_Y`),
    alternating extrema, oldest first.
``rev`` : float64 ``(N, m_max + 1)``
    The reversible part ``R``, single-valued and non-decreasing, piecewise
    linear on ``m`` equal pieces of ``[-1, 1]``: its values at the ``m + 1``
    nodes, from ``R(-1) = -rho`` to ``R(1) = rho``.  The model output is
    ``Z = (1 - rho) Y + R(x)`` (:func:`output`), ``Y`` the hysteretic part that
    the memory holds; without a reversible part ``Z = Y``.

Arrays of the compensators and of the plants (one row per channel)
------------------------------------------------------------------
``cfg`` : float64 ``(N, CFG_COLUMNS)``, ``integ`` : float64 ``(N, INTEG_COLUMNS)``
    A compensator's settings and integrator state, see :func:`update`.
``pcfg`` : float64 ``(N, PCFG_COLUMNS)``, ``pstate`` : float64 ``(N, PSTATE_COLUMNS)``
    A plant's settings and state, see :func:`plant_step`.

Every column is named once, by the ``INFO_``, ``CUR_``, ``STK_``, ``CFG_``,
``INTEG_``, ``PCFG_`` and ``PSTATE_`` constants below (plain integers, frozen into
the compiled code); :func:`channel_arrays`, :func:`compensator_arrays` and
:func:`plant_arrays` allocate the arrays.

Memory bound: in discrete mode an extremum is wiped out as soon as the input
reaches its threshold class (no relay threshold between them: the relays'
states are then the same), so the stack's maxima pass ever fewer thresholds and
its minima ever more, at most ``n + 2`` entries.  The continuous output depends
on every real extremum, so its stack is capped at ``cap = n + 64`` entries (the
demagnetized state needs ``n``); a reversal beyond that forgets the innermost
pair below it (the output stays continuous; later outputs on the wiped-out
branch may differ by the weight between the forgotten and the kept extrema).
"""

import math
import os


def _cache_dir():
    """
    Point numba's cache at a writable directory when the package's is read-only.

    A colcon install space may be read-only; then ``$ROS_HOME/numba_cache``
    (or ``~/.cache/preisach_ff/numba``) holds the compiled kernels.  Returns that
    directory, or None when the package directory (``__pycache__``) is used (or
    ``NUMBA_CACHE_DIR`` says where).  Only ``numba.config`` is set, before the
    kernels are decorated (numba keeps a value set there until a ``NUMBA_``
    variable changes): the process environment, which child processes inherit,
    is left alone.
    """
    if os.environ.get('NUMBA_CACHE_DIR'):
        return None
    here = os.path.dirname(os.path.abspath(__file__))
    pycache = os.path.join(here, '__pycache__')
    target = pycache if os.path.isdir(pycache) else here
    if os.access(target, os.W_OK):
        return None
    ros_home = os.environ.get('ROS_HOME')
    return (os.path.join(ros_home, 'numba_cache') if ros_home
            else os.path.join(os.path.expanduser('~'), '.cache', 'preisach_ff', 'numba'))


CACHE_DIR = _cache_dir()

import numba  # noqa: E402  (after the cache directory is chosen)
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from .options import (GRID_LAST, GRID_PERIOD, GRID_REGULAR, GRID_STARTED,  # noqa: E402
                      GRID_TOLERANCE, HISTOGRAM_COUNT, HISTOGRAM_MAX, HISTOGRAM_TOTAL)

if CACHE_DIR is not None:
    numba.config.CACHE_DIR = CACHE_DIR

__all__ = ['CACHE_DIR', 'EXTRA_DEPTH', 'jit_options', 'tables', 'everett', 'step', 'run',
           'solve', 'output', 'solve_output', 'update', 'plant_step', 'closed_loop',
           'channel_arrays', 'compensator_arrays', 'plant_arrays', 'EXPLICIT', 'IMPLICIT',
           'INVERSE', 'INFO_TABLE', 'INFO_MESH', 'INFO_CONTINUOUS', 'INFO_DEPTH',
           'INFO_PIECES', 'INFO_COLUMNS', 'CUR_X', 'CUR_Y', 'CUR_RISING', 'CUR_SLOPE',
           'CUR_COLUMNS', 'STK_X', 'STK_Y', 'CFG_METHOD', 'CFG_GAIN', 'CFG_STEP', 'CFG_U_LO',
           'CFG_U_HI', 'CFG_X_LO', 'CFG_X_HI', 'CFG_U_MID', 'CFG_U_HALF', 'CFG_Y_MID',
           'CFG_Y_HALF', 'CFG_RAMP', 'CFG_COLUMNS', 'INTEG_U', 'INTEG_Y', 'INTEG_R', 'INTEG_T',
           'INTEG_D',
           'INTEG_COLUMNS', 'PCFG_TAU', 'PCFG_NOISE', 'PCFG_U_SUM', 'PCFG_U_DIFF',
           'PCFG_Y_MID', 'PCFG_Y_HALF', 'PCFG_COLUMNS', 'PSTATE_INPUT', 'PSTATE_T',
           'PSTATE_HELD', 'PSTATE_COLUMNS', 'histogram_add', 'grid_steady', 'grid_take',
           'compensator_message', 'plant_message', 'MSG_GENERAL', 'MSG_NON_FINITE_COMMAND',
           'MSG_COMMAND', 'MSG_COMMAND_AND_STATE', 'CTL_FIRST', 'CTL_HAS_FIRST', 'CTL_LAST',
           'CTL_HAS_LAST', 'CTL_COMMAND_SIZE', 'CTL_DECIMATION', 'CTL_COLUMNS', 'state_due']

#: The kernels' array arguments: C-contiguous float64 and int64 arrays.
Floats = NDArray[np.float64]
Ints = NDArray[np.int64]
#: Stack entries beyond ``n`` in continuous mode (see the module docstring).
EXTRA_DEPTH = 64
#: Method codes of :func:`update` (column :data:`CFG_METHOD` of ``cfg``).
EXPLICIT, IMPLICIT, INVERSE = 0, 1, 2

# ---------------------------------------------------------------------- array columns
#: Columns of ``info``: table index, mesh, continuous (0/1), memory depth, reversible pieces.
INFO_TABLE, INFO_MESH, INFO_CONTINUOUS, INFO_DEPTH, INFO_PIECES = 0, 1, 2, 3, 4
INFO_COLUMNS = 5
#: Columns of ``cur``: input x, hysteretic output Y, rising (0/1), unit slope bound S.
CUR_X, CUR_Y, CUR_RISING, CUR_SLOPE = 0, 1, 2, 3
CUR_COLUMNS = 4
#: Columns of a reversal point ``stk[k, i]``: its input x and hysteretic output Y.
STK_X, STK_Y = 0, 1
#: Columns of ``cfg``: method code, gain K, largest explicit step h, command limits
#: (physical, then normalized; within the model's input range), the affine maps, the
#: rate (output units/s) at which the transfer offset of a model swap decays.
(CFG_METHOD, CFG_GAIN, CFG_STEP, CFG_U_LO, CFG_U_HI, CFG_X_LO, CFG_X_HI,
 CFG_U_MID, CFG_U_HALF, CFG_Y_MID, CFG_Y_HALF, CFG_RAMP) = range(12)
CFG_COLUMNS = 12
#: Columns of ``integ``: command u, model output y*, reference r, time t (physical units),
#: and the transfer offset d of a model swap (the loop integrates ``r - y* - d``).
INTEG_U, INTEG_Y, INTEG_R, INTEG_T, INTEG_D = 0, 1, 2, 3, 4
INTEG_COLUMNS = 5
#: Columns of ``pcfg``: lag tau, noise std, u_min + u_max, u_max - u_min, y_mid, y_half.
PCFG_TAU, PCFG_NOISE, PCFG_U_SUM, PCFG_U_DIFF, PCFG_Y_MID, PCFG_Y_HALF = range(6)
PCFG_COLUMNS = 6
#: Columns of ``pstate``: lagged input, time of the last command, held command.
PSTATE_INPUT, PSTATE_T, PSTATE_HELD = 0, 1, 2
PSTATE_COLUMNS = 3


def jit_options() -> dict[str, bool]:
    """
    Return the ``numba.njit`` options of every kernel: cached, GIL released, no NRT.

    The kernels allocate nothing, so they run without numba's reference-counting
    runtime (NRT): an array passed between kernels then costs no atomic increments
    (some 40 ns a call).  numba offers that only as the private option ``_nrt``
    (numba/numba#1204 declined to make it public); it is used here alone, and
    ``test/test_structure.py`` fails if the pinned numba stops honouring it.
    """
    return {'cache': True, 'nogil': True, '_nrt': False}


_jit = numba.njit(**jit_options())


def channel_arrays(count: int, n_max: int, m_max: int
                   ) -> tuple[Ints, Floats, Floats, Floats]:
    """Return zeroed ``(info, cur, stk, rev)`` for ``count`` channels (mesh, pieces at most)."""
    return (np.zeros((count, INFO_COLUMNS), dtype=np.int64), np.zeros((count, CUR_COLUMNS)),
            np.zeros((count, n_max + EXTRA_DEPTH, 2)), np.zeros((count, m_max + 1)))


def compensator_arrays(count: int) -> tuple[Floats, Floats]:
    """Return ``(cfg, integ)`` for ``count`` compensators: zero settings, no state (NaN)."""
    integ = np.full((count, INTEG_COLUMNS), math.nan)
    integ[:, INTEG_D] = 0.0
    return np.zeros((count, CFG_COLUMNS)), integ


def plant_arrays(count: int) -> tuple[Floats, Floats]:
    """Return zeroed ``(pcfg, pstate)`` for ``count`` plants."""
    return np.zeros((count, PCFG_COLUMNS)), np.zeros((count, PSTATE_COLUMNS))


def tables(w: Floats) -> Floats:
    """Return the Everett table ``G`` of normalized weights ``w`` (shape ``(n+1, n+1)``)."""
    n = w.shape[0]
    suffix = np.zeros((n, n + 1))
    suffix[:, :n] = np.cumsum(w[:, ::-1], axis=1)[:, ::-1]
    g = np.zeros((n + 1, n + 1))
    g[1:] = np.cumsum(suffix, axis=0)
    return g


# ---------------------------------------------------------------------- mesh helpers
@_jit
def _center(k, n):
    return -1.0 + (k + 0.5) * (2.0 / n)


@_jit
def _edge(k, n):
    return -1.0 + k * (2.0 / n)


@_jit
def _count_le(x, n):
    """Count the thresholds ``c_k <= x``, in O(1)."""
    h = 2.0 / n
    k = min(max(int(math.floor((x + 1.0) * (0.5 * n) + 0.5)), 0), n)
    while k < n and -1.0 + (k + 0.5) * h <= x:
        k += 1
    while k > 0 and -1.0 + (k - 0.5) * h > x:
        k -= 1
    return k


@_jit
def _count_lt(x, n):
    """Count the thresholds ``c_k < x``, in O(1)."""
    h = 2.0 / n
    k = min(max(int(math.ceil((x + 1.0) * (0.5 * n) - 0.5)), 0), n)
    while k < n and -1.0 + (k + 0.5) * h < x:
        k += 1
    while k > 0 and -1.0 + (k - 0.5) * h >= x:
        k -= 1
    return k


@_jit
def _cell(x, n):
    """Cell index and fraction of ``x`` in ``[-1, 1]``, ``x = e_k + f h``."""
    z = (x + 1.0) * (0.5 * n)
    k = min(int(z), n - 1)
    return k, z - k


@_jit
def _diag(G, ti, k):
    """Weight of the diagonal cell ``(k, k)``."""
    return G[ti, k + 1, k]


@_jit
def _weight(G, ti, p, q):
    """Weight of the cell ``(p, q)``, ``p > q``."""
    return G[ti, p + 1, q] - G[ti, p, q] - G[ti, p + 1, q + 1] + G[ti, p, q + 1]


@_jit
def _row(G, ti, p, q):
    """Sum of the weights ``(p, j)`` for ``q < j < p``."""
    return G[ti, p + 1, q + 1] - G[ti, p, q + 1] - G[ti, p + 1, p]


@_jit
def _col(G, ti, p, q):
    """Sum of the weights ``(i, q)`` for ``q < i < p``."""
    return G[ti, p, q] - G[ti, p, q + 1] - G[ti, q + 1, q]


# ---------------------------------------------------------------------- Everett function
@_jit
def _tie(G, ti, n, k, x):
    """
    Weight of the diagonal relay ``alpha = beta = c_k`` when ``x == c_k``.

    At ``u = alpha = beta`` both switching rules hold; ``u >= alpha`` takes
    precedence, so such a relay is up and neither rises from nor falls to x.
    """
    return G[ti, k + 1, k] if k < n and _center(k, n) == x else 0.0


@_jit
def _cells(G, ti, p, s, q, t):
    """Continuous Everett function, alpha in cell p (fraction s), beta in cell q (t)."""
    # identification.rows._everett_terms writes these coefficients of G once more, as
    # sparse rows of the unknown table (see step); the same test holds the two equal.
    if p == q:
        return (s - t) * (s - t) * _diag(G, ti, p)
    u = 1.0 - t
    return (G[ti, p, q + 1] + s * _row(G, ti, p, q) + u * _col(G, ti, p, q)
            + s * u * _weight(G, ti, p, q) + s * s * _diag(G, ti, p) + u * u * _diag(G, ti, q))


@_jit
def _everett(G, ti, n, cont, alpha, beta):
    if cont:
        p, s = _cell(alpha, n)
        q, t = _cell(beta, n)
        return _cells(G, ti, p, s, q, t)
    return G[ti, _count_le(alpha, n), _count_lt(beta, n)]


@_jit
def everett(G: Floats, info: Ints, k: int, alpha: float, beta: float) -> float:
    """Everett function ``E(alpha, beta)`` of channel k (normalized, clipped to [-1, 1])."""
    alpha = min(max(alpha, -1.0), 1.0)
    beta = min(max(beta, -1.0), 1.0)
    if not alpha > beta:
        return 0.0
    return _everett(G, info[k, INFO_TABLE], info[k, INFO_MESH], info[k, INFO_CONTINUOUS] != 0,
                    alpha, beta)


# ---------------------------------------------------------------------- operator step
@_jit
def step(G: Floats, info: Ints, cur: Floats, stk: Floats, k: int, x: float) -> float:
    """Apply the normalized input x to channel k; return the output (eq. (3))."""
    # The same walk as identification.rows._walk, written twice on purpose: this one
    # evaluates a table of numbers, compiled and scalar on the 1 kHz path; that one builds
    # the whole record's rows as coefficients of the unknown table (vectorized numpy).
    # test_identify.test_design_rows_reproduce_the_model_output holds them equal.
    if x == cur[k, CUR_X]:
        return cur[k, CUR_Y]
    if x >= 1.0 or x <= -1.0:
        sat = 1.0 if x > 0.0 else -1.0
        cur[k, CUR_X], cur[k, CUR_Y], cur[k, CUR_RISING] = sat, sat, 1.0 if sat < 0.0 else 0.0
        stk[k, 0, STK_X], stk[k, 0, STK_Y] = sat, sat
        info[k, INFO_DEPTH] = 1
        return sat
    ti, n, cont = info[k, INFO_TABLE], info[k, INFO_MESH], info[k, INFO_CONTINUOUS] != 0
    depth = info[k, INFO_DEPTH]
    rising = x > cur[k, CUR_X]
    if rising != (cur[k, CUR_RISING] != 0.0):
        if depth == stk.shape[1]:        # continuous only: forget the innermost pair
            depth -= 2
        stk[k, depth, STK_X], stk[k, depth, STK_Y] = cur[k, CUR_X], cur[k, CUR_Y]
        depth += 1
        cur[k, CUR_RISING] = 1.0 if rising else 0.0
    if cont:
        if rising:
            while depth > 1 and x >= stk[k, depth - 2, STK_X]:
                depth -= 2
        else:
            while depth > 1 and x <= stk[k, depth - 2, STK_X]:
                depth -= 2
    else:   # wipe out extrema of the same threshold class (no relay between them)
        h = 2.0 / n
        if rising:
            c = _count_le(x, n)
            while depth > 1 and (x >= stk[k, depth - 2, STK_X] or (
                    stk[k, depth - 2, STK_X] - x < h
                    and c == _count_le(stk[k, depth - 2, STK_X], n))):
                depth -= 2
        else:
            c = _count_lt(x, n)
            while depth > 1 and (x <= stk[k, depth - 2, STK_X] or (
                    x - stk[k, depth - 2, STK_X] < h
                    and c == _count_lt(stk[k, depth - 2, STK_X], n))):
                depth -= 2
        if depth < 1:    # the saturated base's class: saturated, then moved to x
            depth, rising = 1, not rising
            cur[k, CUR_RISING] = 1.0 if rising else 0.0
        origin, y0 = stk[k, depth - 1, STK_X], stk[k, depth - 1, STK_Y]
        if rising:
            b = _count_lt(origin, n)
            y = y0 + 2.0 * (G[ti, _count_le(x, n), b] - _tie(G, ti, n, b, origin))
        else:
            b = _count_lt(x, n)
            a = _count_le(origin, n)
            y = y0 - 2.0 * (G[ti, a, b] - _tie(G, ti, n, b, x) if b < a else 0.0)
        info[k, INFO_DEPTH] = depth
        cur[k, CUR_X], cur[k, CUR_Y] = x, y
        return y
    if rising:
        y = stk[k, depth - 1, STK_Y] + 2.0 * _everett(G, ti, n, True, x, stk[k, depth - 1, STK_X])
    else:
        y = stk[k, depth - 1, STK_Y] - 2.0 * _everett(G, ti, n, True, stk[k, depth - 1, STK_X], x)
    info[k, INFO_DEPTH] = depth
    cur[k, CUR_X], cur[k, CUR_Y] = x, y
    return y


@_jit
def run(G: Floats, info: Ints, cur: Floats, stk: Floats, k: int, xs: Floats, out: Floats) -> None:
    """Apply the normalized inputs xs to channel k in turn; outputs into ``out``."""
    for i in range(xs.shape[0]):
        out[i] = step(G, info, cur, stk, k, xs[i])


# ---------------------------------------------------------------------- branch solver
@_jit
def _quadratic_root(qa, qb, qc, lo, hi):
    """Root of ``qa s^2 + qb s + qc`` in ``[lo, hi]``, where it changes sign (monotone)."""
    if abs(qa) <= 1e-14 * (abs(qb) + abs(qc)):
        root = -qc / qb if qb != 0.0 else lo
    else:
        disc = math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))
        q = -0.5 * (qb + math.copysign(disc, qb))
        r1 = q / qa
        r2 = qc / q if q != 0.0 else r1
        mid = 0.5 * (lo + hi)
        root = r1 if abs(r1 - mid) <= abs(r2 - mid) else r2
    return min(max(root, lo), hi)


@_jit
def _branch_discrete(G, ti, n, rising, x, limit, origin, y0, a, c, d):
    """Solve on one discrete branch: the output is constant between thresholds."""
    if rising:
        b = _count_lt(origin, n)
        tie = _tie(G, ti, n, b, origin)
        k = _count_le(x, n)
        while True:
            x_end = min(_center(k, n), limit) if k < n else limit
            cy = c * (y0 + 2.0 * (G[ti, k, b] - tie))
            if a * x_end + cy >= d:
                return (min(max((d - cy) / a, x), x_end) if a != 0.0 else x), True
            if x_end >= limit:
                return limit, False
            x, k = x_end, k + 1
    top = _count_le(origin, n)
    k = _count_lt(x, n)
    while True:
        x_end = max(_center(k - 1, n), limit) if k > 0 else limit
        cy = c * (y0 - 2.0 * G[ti, top, k])
        if a * x_end + cy <= d:
            return (max(min((d - cy) / a, x), x_end) if a != 0.0 else x), True
        if x_end <= limit:
            return limit, False
        x, k = x_end, k - 1


@_jit
def _branch_continuous(G, ti, n, rising, x, limit, origin, y0, a, c, d):
    """
    Solve on one continuous branch, cell by cell.

    In a cell the Everett function is ``A + B s + C s^2`` in the moving
    coordinate's fraction ``s`` (see :func:`_cells`), so the root of
    ``a x + c y = d`` is that of a quadratic.
    """
    h = 2.0 / n
    if rising:
        q, t = _cell(origin, n)
        tq = 1.0 - t
        p, s = _cell(x, n)
        while True:
            e_p = _edge(p, n)
            x_end = min(_edge(p + 1, n), limit)
            s_end = (x_end - e_p) / h
            wpp = _diag(G, ti, p)
            if p == q:
                k0, k1, k2 = t * t * wpp, -2.0 * t * wpp, wpp
            else:
                k0 = G[ti, p, q + 1] + tq * _col(G, ti, p, q) + tq * tq * _diag(G, ti, q)
                k1, k2 = _row(G, ti, p, q) + tq * _weight(G, ti, p, q), wpp
            if a * x_end + c * (y0 + 2.0 * (k0 + s_end * (k1 + s_end * k2))) >= d:
                sig = _quadratic_root(2.0 * c * k2, a * h + 2.0 * c * k1,
                                      a * e_p + c * (y0 + 2.0 * k0) - d, s, s_end)
                return e_p + sig * h, True
            if x_end >= limit:
                return limit, False
            x, p, s = x_end, p + 1, 0.0
    p, s = _cell(origin, n)
    q, t = _cell(x, n)
    if t <= 0.0 and q > 0:
        q, t = q - 1, 1.0
    tau = 1.0 - t
    while True:
        e_q1 = _edge(q + 1, n)
        x_end = max(_edge(q, n), limit)
        tau_end = (e_q1 - x_end) / h
        wqq = _diag(G, ti, q)
        if p == q:
            k0, k1, k2 = (s - 1.0) * (s - 1.0) * wqq, 2.0 * (s - 1.0) * wqq, wqq
        else:
            k0 = G[ti, p, q + 1] + s * _row(G, ti, p, q) + s * s * _diag(G, ti, p)
            k1, k2 = _col(G, ti, p, q) + s * _weight(G, ti, p, q), wqq
        if a * x_end + c * (y0 - 2.0 * (k0 + tau_end * (k1 + tau_end * k2))) <= d:
            sig = _quadratic_root(-2.0 * c * k2, -a * h - 2.0 * c * k1,
                                  a * e_q1 + c * (y0 - 2.0 * k0) - d, tau, tau_end)
            return e_q1 - sig * h, True
        if x_end <= limit:
            return limit, False
        x, q, tau = x_end, q - 1, 0.0


@_jit
def _walk(G, info, cur, stk, k, a, c, d, lo, hi):
    ti, n, cont = info[k, INFO_TABLE], info[k, INFO_MESH], info[k, INFO_CONTINUOUS] != 0
    slope = cur[k, CUR_SLOPE]
    x, y = cur[k, CUR_X], cur[k, CUR_Y]
    f0 = a * x + c * y
    if f0 == d:
        return x
    rising = f0 < d
    end = hi if rising else lo
    if (end <= x) if rising else (end >= x):
        return end
    depth = info[k, INFO_DEPTH]
    if rising == (cur[k, CUR_RISING] != 0.0):
        origin, y0, bound_at = stk[k, depth - 1, STK_X], stk[k, depth - 1, STK_Y], depth - 2
    else:   # a reversal at the present input, pushed virtually
        origin, y0, bound_at = x, y, depth - 1
    if cont:   # |dY/dx| <= S bounds the root away from x: skip the cells before it
        x = x + (d - f0) / (a + c * slope)
    while True:
        if bound_at >= 0:
            bound, y_bound = stk[k, bound_at, STK_X], stk[k, bound_at, STK_Y]
        else:
            bound, y_bound = end, 0.0
        limit = min(bound, end) if rising else max(bound, end)
        if (x >= limit) if rising else (x <= limit):
            x = limit
        else:
            if cont:
                x, found = _branch_continuous(G, ti, n, rising, x, limit, origin, y0, a, c, d)
            else:
                x, found = _branch_discrete(G, ti, n, rising, x, limit, origin, y0, a, c, d)
            if found:
                return x
        if x != bound or bound_at < 1:
            return x
        origin, y0 = stk[k, bound_at - 1, STK_X], stk[k, bound_at - 1, STK_Y]
        bound_at -= 2
        if cont:
            x = x + (d - a * x - c * y_bound) / (a + c * slope)


@_jit
def solve(G: Floats, info: Ints, cur: Floats, stk: Floats, k: int, a: float, c: float, d: float,
          lo: float, hi: float) -> float:
    """
    Solve ``a x + c Y(x) = d`` for channel k on the normalized plane, ``lo <= x <= hi``.

    ``Y(x)`` is the output if the input moved from its present value to x (with
    wiping-out); the memory is only read.  See
    :meth:`preisach_ff.core.preisach.PreisachModel.solve_normalized`.
    """
    return min(max(_walk(G, info, cur, stk, k, a, c, d, lo, hi), lo), hi)


# ---------------------------------------------------------------------- reversible part
@_jit
def _piece(m, x):
    """Piece ``j`` of ``x`` in ``[-1, 1]`` cut into ``m`` equal pieces, and its fraction."""
    z = (min(max(x, -1.0), 1.0) + 1.0) * (0.5 * m)
    j = min(int(z), m - 1)
    return j, z - j


@_jit
def output(info: Ints, rev: Floats, k: int, x: float, y: float) -> float:
    """Model output ``(1 - rho) Y + R(x)`` of channel k from its hysteretic part ``y``."""
    m = info[k, INFO_PIECES]
    if m == 0:
        return y
    j, f = _piece(m, x)
    return (1.0 - rev[k, m]) * y + rev[k, j] + f * (rev[k, j + 1] - rev[k, j])


@_jit
def solve_output(G: Floats, info: Ints, cur: Floats, stk: Floats, rev: Floats, k: int, a: float,
                 c: float, d: float, lo: float, hi: float) -> float:
    """
    Solve ``a x + c Z(x) = d`` for channel k, ``Z = (1 - rho) Y + R`` (see :func:`output`).

    On a piece of the reversible part ``R(x) = R_j + s_j (x - x_j)``, so the
    equation is ``(a + c s_j) x + c (1 - rho) Y(x) = d - c (R_j - s_j x_j)``,
    solved by :func:`solve` within the piece; the pieces are tried in the
    direction of the root until it lies inside one.
    """
    m = info[k, INFO_PIECES]
    if m == 0:
        return solve(G, info, cur, stk, k, a, c, d, lo, hi)
    hold, width = 1.0 - rev[k, m], 2.0 / m
    x = min(max(cur[k, CUR_X], lo), hi)
    j, f = _piece(m, x)
    rising = a * cur[k, CUR_X] + c * output(info, rev, k, cur[k, CUR_X], cur[k, CUR_Y]) < d
    if not rising and j > 0 and f == 0.0:
        j -= 1
    while True:
        x0 = -1.0 + j * width
        s = (rev[k, j + 1] - rev[k, j]) / width
        p_lo, p_hi = max(lo, x0), min(hi, x0 + width)
        root = solve(G, info, cur, stk, k, a + c * s, c * hold, d - c * (rev[k, j] - s * x0),
                     p_lo, p_hi)
        if rising:
            if root < p_hi or p_hi >= hi or j == m - 1:
                return root
            j += 1
        else:
            if root > p_lo or p_lo <= lo or j == 0:
                return root
            j -= 1


# ---------------------------------------------------------------------- compensator
@_jit
def update(G: Floats, info: Ints, cur: Floats, stk: Floats, rev: Floats, cfg: Floats,
           integ: Floats, k0: int, k1: int, t: float, r: Floats) -> None:
    """
    Advance the compensators of channels ``k0 <= k < k1`` to the sample ``(t, r[k - k0])``.

    ``cfg[k]`` holds the settings (columns ``CFG_*``: method, K, h, the command
    limits ``u_lo, u_hi`` and normalized ``x_lo, x_hi``, the maps ``u_mid,
    u_half, y_mid, y_half``), ``integ[k]`` the state (``INTEG_*``: u, y*, r, t in
    physical units; ``t`` NaN before the first sample or after a resync: the
    sample then only sets the time base; ``d`` the transfer offset).
    Eq. (7): explicit forward Euler in ``ceil(dt / h)`` steps, implicit backward
    Euler ``u + dt K H[u] = u_prev + dt K r`` solved exactly on the branch, or
    the inverse ``H[u] = r``; ``H`` here is the whole model output, reversible
    part included (:func:`output`).  After a model swap the loop integrates
    ``r - d - y*``, ``d`` (the old model's output minus the new one's at the
    swap) moving linearly to 0 at ``CFG_RAMP`` per second, so the command does
    not jump.  Inputs are checked by the caller.
    """
    for k in range(k0, k1):
        rk = r[k - k0]
        if not math.isnan(integ[k, INTEG_T]):
            dt = t - integ[k, INTEG_T]
            d0 = integ[k, INTEG_D]
            if d0 != 0.0:
                fall = cfg[k, CFG_RAMP] * dt
                integ[k, INTEG_D] = d0 - fall if d0 > fall else d0 + fall if d0 < -fall \
                    else 0.0
            rk -= integ[k, INTEG_D]
            method, gain, h = int(cfg[k, CFG_METHOD]), cfg[k, CFG_GAIN], cfg[k, CFG_STEP]
            x_lo, x_hi = cfg[k, CFG_X_LO], cfg[k, CFG_X_HI]
            u_mid, u_half = cfg[k, CFG_U_MID], cfg[k, CFG_U_HALF]
            y_mid, y_half = cfg[k, CFG_Y_MID], cfg[k, CFG_Y_HALF]
            if method == EXPLICIT:
                m = max(1, int(math.ceil(dt / h - 1e-9)))
                gn = dt / m * gain * y_half / u_half
                r0 = (integ[k, INTEG_R] - d0 - y_mid) / y_half
                dr = (rk - integ[k, INTEG_R] + d0) / (m * y_half)
                x = (integ[k, INTEG_U] - u_mid) / u_half
                y = (integ[k, INTEG_Y] - y_mid) / y_half
                for i in range(1, m + 1):
                    x += gn * (r0 + i * dr - y)
                    x = x_lo if x < x_lo else x_hi if x > x_hi else x
                    y = output(info, rev, k, x, step(G, info, cur, stk, k, x))
            else:
                if method == INVERSE:
                    a, c, d = 0.0, 1.0, (rk - y_mid) / y_half
                else:
                    kd = dt * gain
                    a, c = 1.0, kd * y_half / u_half
                    d = (integ[k, INTEG_U] - u_mid + kd * (rk - y_mid)) / u_half
                x = solve_output(G, info, cur, stk, rev, k, a, c, d, x_lo, x_hi)
                y = output(info, rev, k, x, step(G, info, cur, stk, k, x))
            # a command at a limit is the limit itself
            integ[k, INTEG_U] = (cfg[k, CFG_U_LO] if x == x_lo else cfg[k, CFG_U_HI]
                                 if x == x_hi else u_mid + u_half * x)
            integ[k, INTEG_Y] = y_mid + y_half * y
        integ[k, INTEG_R], integ[k, INTEG_T] = r[k - k0], t


# ---------------------------------------------------------------------- plant
@_jit
def plant_step(G: Floats, info: Ints, cur: Floats, stk: Floats, rev: Floats, pcfg: Floats,
               pstate: Floats, k0: int, k1: int, t: float, u: Floats, out: Floats) -> None:
    """
    Apply the command ``u[k - k0]`` at time t to the plants ``k0 <= k < k1``.

    ``pcfg[k]`` holds the settings (columns ``PCFG_*``: tau, noise_std, u_min +
    u_max, u_max - u_min, y_mid, y_half), ``pstate[k]`` the state
    (``PSTATE_*``: lagged input, time, held command; time NaN before the first
    command).  The first-order lag is integrated exactly over the zero-order hold;
    the output (without noise) goes to ``out[k - k0]``.
    """
    for k in range(k0, k1):
        uk = u[k - k0]
        tau = pcfg[k, PCFG_TAU]
        if tau == 0.0 or math.isnan(pstate[k, PSTATE_T]):
            pstate[k, PSTATE_INPUT] = uk
        elif t > pstate[k, PSTATE_T]:
            pstate[k, PSTATE_INPUT] += (1.0 - math.exp(-(t - pstate[k, PSTATE_T]) / tau)) * (
                pstate[k, PSTATE_HELD] - pstate[k, PSTATE_INPUT])
        pstate[k, PSTATE_T], pstate[k, PSTATE_HELD] = t, uk
        x = (2.0 * pstate[k, PSTATE_INPUT] - pcfg[k, PCFG_U_SUM]) / pcfg[k, PCFG_U_DIFF]
        y = output(info, rev, k, x, step(G, info, cur, stk, k, x))
        out[k - k0] = pcfg[k, PCFG_Y_MID] + pcfg[k, PCFG_Y_HALF] * y


# ---------------------------------------------------------------------- closed loop
@_jit
def closed_loop(G: Floats, info: Ints, cur: Floats, stk: Floats, rev: Floats, cfg: Floats,
                integ: Floats, PG: Floats, pinfo: Ints, pcur: Floats, pstk: Floats, prev: Floats,
                pcfg: Floats, pstate: Floats, times: Floats, r: Floats, noise: Floats,
                u_out: Floats, ym_out: Floats, y_out: Floats) -> None:
    """
    Run compensators and plants over the samples ``(times[i], r[i])`` (Fig. 1).

    The commands of sample i drive the plants at ``times[i]``; ``u_out``,
    ``ym_out`` (``y*``) and ``y_out`` (plant output plus ``noise[i]``) get one
    row per sample.  Inputs are checked by the caller.
    """
    m = r.shape[1]
    first = np.int64(0)     # not a literal 0: the same compiled update as from Python
    for i in range(times.shape[0]):
        update(G, info, cur, stk, rev, cfg, integ, first, m, times[i], r[i])
        for k in range(m):
            u_out[i, k], ym_out[i, k] = integ[k, INTEG_U], integ[k, INTEG_Y]
        plant_step(PG, pinfo, pcur, pstk, prev, pcfg, pstate, first, m, times[i], u_out[i],
                   y_out[i])
        for k in range(m):
            y_out[i, k] += noise[i, k]


# ---------------------------------------------------------------------- messages
# The loop nodes' per-message work on CDR bytes (preisach_ff.io.loop_step lays the
# messages out): one call from the received bytes to the bytes to publish.  Here, in
# this file, because numba's cache of a function is invalidated only by changes to
# its own file, not to the kernels it calls.

#: Status of a message kernel: handled by the caller's general path (nothing changed),
#: a non-finite command (nothing to publish), published: the command, and the state too.
MSG_GENERAL, MSG_NON_FINITE_COMMAND, MSG_COMMAND, MSG_COMMAND_AND_STATE = 0, -1, 1, 2
#: Columns of a compensator's message state ``ctl`` (int64): first and last accepted
#: reference stamp (ns) and whether they are set (0/1), the size of the command
#: written and the state decimation.
CTL_FIRST, CTL_HAS_FIRST, CTL_LAST, CTL_HAS_LAST, CTL_COMMAND_SIZE, CTL_DECIMATION = range(6)
CTL_COLUMNS = 6
#: Largest stamp a fast path takes (ns): ``sec`` fits an int32.
_MAX_STAMP = (2 ** 31 - 1) * 1_000_000_000


@_jit
def histogram_add(bins: Ints, sums: Floats, seconds: float, low: float,
                  per_decade: float) -> None:
    """Add ``seconds`` to a logarithmic histogram from ``low`` (``HISTOGRAM_*`` sums)."""
    k = int(math.log10(max(seconds, low) / low) * per_decade)
    bins[min(k, bins.shape[0] - 1)] += 1
    sums[HISTOGRAM_COUNT] += 1.0
    sums[HISTOGRAM_TOTAL] += seconds
    if sums[HISTOGRAM_COUNT] > 1.0:
        sums[HISTOGRAM_MAX] = max(sums[HISTOGRAM_MAX], seconds)
    else:
        sums[HISTOGRAM_MAX] = seconds


@_jit
def grid_steady(grid: Ints, stamp: int, timeout: float) -> bool:
    """Whether ``stamp`` is a stamp grid's next sample, none missing, no pause, no learning."""
    if grid[GRID_PERIOD] == 0 or grid[GRID_STARTED] == 0:
        return False
    step = stamp - grid[GRID_LAST]
    return 0 < step and step <= 1.5 * grid[GRID_PERIOD] and step <= timeout


@_jit
def grid_take(grid: Ints, stamp: int) -> None:
    """
    Move a stamp grid to the steady ``stamp`` (:func:`grid_steady`).

    A step within :data:`~preisach_ff.core.options.GRID_TOLERANCE` of the period
    extends the grid's run of steps on it (``GRID_REGULAR``), any other ends it: the
    same rule as :meth:`~preisach_ff.experiment.pairing.StampGrid.observe`.
    """
    step = stamp - grid[GRID_LAST]
    if abs(step - grid[GRID_PERIOD]) <= GRID_TOLERANCE * grid[GRID_PERIOD]:
        grid[GRID_REGULAR] += 1
    else:
        grid[GRID_REGULAR] = 0
    grid[GRID_LAST] = stamp


@_jit
def state_due(decimation: int, stamp: int, first: int, period: int) -> bool:
    """
    Whether the state of the reference stamped ``stamp`` goes with its command.

    Every ``decimation``-th sample of the stamp grid (period ``period``, 0 while
    unknown: none) from the time base ``first``: the sample index
    ``round((stamp - first) / period)`` a multiple of ``decimation``, so that a
    reference lost takes its state with it and the state's stamps stay on a grid.
    """
    if decimation == 1:
        return True
    if period <= 0:
        return False
    return (stamp - first + period // 2) // period % decimation == 0


@_jit
def _uint32(data, at):
    return (np.int64(data[at]) | np.int64(data[at + 1]) << 8 | np.int64(data[at + 2]) << 16
            | np.int64(data[at + 3]) << 24)


@_jit
def _put_uint32(out, at, value):
    for i in range(4):
        out[at + i] = (value >> (8 * i)) & 0xFF


@_jit
def _stamp(data):
    """Return the header stamp (ns) of CDR bytes, -1 when it is negative."""
    sec = _uint32(data, 4)
    if sec >= 2 ** 31:
        return -1
    return sec * 1_000_000_000 + _uint32(data, 8)


@_jit
def _put_stamp(out, stamp):
    _put_uint32(out, 4, stamp // 1_000_000_000)
    _put_uint32(out, 8, stamp % 1_000_000_000)


@_jit
def _matches(data, expect, mask):
    """Whether ``data`` holds ``expect`` wherever ``mask`` is set (and is long enough)."""
    if data.shape[0] < expect.shape[0]:
        return False
    for i in range(expect.shape[0]):
        if mask[i] and data[i] != expect[i]:
            return False
    return True


@_jit
def _put_command(out, prefix, stamp, values, n):
    """
    Write a ``Float64MultiArray`` of ``values[:n]`` labelled ``prefix + str(stamp)``.

    One dimension (size and stride ``n``), data offset 0, padding zero; returns its size.
    """
    digits = 1
    while digits < 19 and stamp >= 10 ** digits:
        digits += 1
    label = prefix.shape[0] + digits
    out[0], out[1], out[2], out[3] = 0, 1, 0, 0
    _put_uint32(out, 4, 1)
    _put_uint32(out, 8, label + 1)
    at = 12
    for i in range(prefix.shape[0]):
        out[at + i] = prefix[i]
    rest = stamp
    for i in range(digits - 1, -1, -1):
        out[at + prefix.shape[0] + i] = 48 + rest % 10
        rest //= 10
    at += label
    out[at] = 0
    at += 1
    while (at - 4) % 4:
        out[at] = 0
        at += 1
    _put_uint32(out, at, n)
    _put_uint32(out, at + 4, n)
    _put_uint32(out, at + 8, 0)
    _put_uint32(out, at + 12, n)
    at += 16
    while n and (at - 4) % 8:
        out[at] = 0
        at += 1
    view = out[at:at + 8 * n].view(np.float64)
    for k in range(n):
        view[k] = values[k]
    return at + 8 * n


@_jit
def compensator_message(data: NDArray[np.uint8], now_ns: int, expect: NDArray[np.uint8],
                        mask: NDArray[np.uint8], ctl: Ints, timeout: float, grid: Ints,
                        late_bins: Ints, late_sums: Floats, low: float, per_decade: float,
                        G: Floats, info: Ints, cur: Floats, stk: Floats, rev: Floats,
                        cfg: Floats, integ: Floats, r: Floats, saturation: Ints,
                        prefix: NDArray[np.uint8], command: NDArray[np.uint8],
                        state: NDArray[np.uint8]) -> int:
    """
    Answer a compensator's reference in CDR bytes with its command and state, or not.

    Takes the common reference only: the layout ``expect`` where ``mask`` is set
    (exactly the channels, in order; positions from ``expect``'s end), its stamp
    the next on the stamp grid ``grid`` with none missing, after the last accepted
    one (``ctl``) by at most ``timeout``, every reference finite and the time
    ``(stamp - first) * 1e-9`` after every channel's.  Then: the references into
    ``r`` (one per channel), :func:`update` of every channel (a swap's
    transfer offset as the general path), and, with every command finite (else
    :data:`MSG_NON_FINITE_COMMAND`: the sample is rejected, its lateness and stamp
    not counted), lateness into the histogram, the stamp into the grid, the
    command into ``command`` (labelled ``prefix``
    and the stamp; its size into ``ctl``), ``u, y*, e`` per channel into the
    state message template ``state`` if due (every ``CTL_DECIMATION``-th
    sample of the grid, :func:`state_due`), the saturated channels counted.  Returns a status
    ``MSG_*``; :data:`MSG_GENERAL` changes nothing.
    """
    n = integ.shape[0]
    at = expect.shape[0]
    if not _matches(data, expect, mask) or data.shape[0] < at + 8 * n:
        return MSG_GENERAL
    stamp = _stamp(data)
    if (stamp < 0 or stamp > _MAX_STAMP or not ctl[CTL_HAS_FIRST] or not ctl[CTL_HAS_LAST]
            or not grid_steady(grid, stamp, timeout)):
        return MSG_GENERAL
    step = stamp - ctl[CTL_LAST]
    if step <= 0 or step > timeout:
        return MSG_GENERAL
    received = data[at:at + 8 * n].view(np.float64)
    t = (stamp - ctl[CTL_FIRST]) * 1e-9
    for k in range(n):
        if not math.isfinite(received[k]) or not (math.isnan(integ[k, INTEG_T])
                                                  or t > integ[k, INTEG_T]):
            return MSG_GENERAL
    for k in range(n):   # into a writable array: update's one compiled specialization
        r[k] = received[k]
    update(G, info, cur, stk, rev, cfg, integ, 0, n, t, r)
    for k in range(n):
        if not math.isfinite(integ[k, INTEG_U]):
            return MSG_NON_FINITE_COMMAND   # rejected: no lateness, the grid unmoved
    histogram_add(late_bins, late_sums, (now_ns - stamp) * 1e-9, low, per_decade)
    grid_take(grid, stamp)
    ctl[CTL_LAST] = stamp
    ctl[CTL_COMMAND_SIZE] = _put_command(command, prefix, stamp, integ[:, INTEG_U], n)
    for k in range(n):
        u = integ[k, INTEG_U]
        if u <= cfg[k, CFG_U_LO] or u >= cfg[k, CFG_U_HI]:
            saturation[k] += 1
    if not state_due(ctl[CTL_DECIMATION], stamp, ctl[CTL_FIRST], grid[GRID_PERIOD]):
        return MSG_COMMAND
    _put_stamp(state, stamp)
    values = state[state.shape[0] - 8 - 24 * n:state.shape[0] - 8].view(np.float64)
    for k in range(n):
        values[3 * k] = integ[k, INTEG_U]
        values[3 * k + 1] = integ[k, INTEG_Y]
        values[3 * k + 2] = integ[k, INTEG_R] - integ[k, INTEG_Y]
    return MSG_COMMAND_AND_STATE


@_jit
def _label_stamp(data, at, size, prefix):
    """Return the stamp of a label ``prefix + digits`` of ``size`` bytes at ``at``, or -1."""
    digits = size - prefix.shape[0]
    if digits < 1 or digits > 19:
        return -1
    for i in range(prefix.shape[0]):
        if data[at + i] != prefix[i]:
            return -1
    value = np.int64(0)
    for i in range(at + prefix.shape[0], at + size):
        d = np.int64(data[i]) - 48
        if d < 0 or d > 9 or value > (9223372036854775807 - d) // 10:
            return -1
        value = value * 10 + d
    return value


@_jit
def plant_message(data: NDArray[np.uint8], now_ns: int, prefix: NDArray[np.uint8], ctl: Ints,
                  timeout: float, grid: Ints, late_bins: Ints, late_sums: Floats, low: float,
                  per_decade: float, G: Floats, info: Ints, cur: Floats, stk: Floats,
                  rev: Floats, pcfg: Floats, pstate: Floats, u: Floats, y: Floats,
                  output: NDArray[np.uint8]) -> int:
    """
    Answer a plant's command in CDR bytes with its output message, or not.

    Takes the common command only: a ``Float64MultiArray`` of one dimension
    labelled ``prefix`` and the stamp (decimal digits), one finite value per
    channel, its stamp the next on the stamp grid ``grid`` with none missing
    (steps up to ``timeout``), the time base set (``ctl[CTL_FIRST]``, applied at
    ``(now_ns - first) * 1e-9``).  Then: lateness into the histogram, the stamp
    into the grid, the commands into ``u``, :func:`plant_step` of every channel
    (outputs into ``y``, without noise), the stamp and outputs into the output message template
    ``output``.  Returns :data:`MSG_COMMAND`, or :data:`MSG_GENERAL` having
    changed nothing.
    """
    n = y.shape[0]
    if (data.shape[0] < 16 or data[0] != 0 or data[1] != 1 or data[2] != 0 or data[3] != 0
            or _uint32(data, 4) != 1 or not ctl[CTL_HAS_FIRST]):
        return MSG_GENERAL
    size = _uint32(data, 8)
    at = 12 + size
    if size < 1 or at > data.shape[0]:
        return MSG_GENERAL
    stamp = _label_stamp(data, 12, size - 1, prefix)
    at += -(at - 4) % 4
    if stamp < 0 or stamp > _MAX_STAMP or at + 16 > data.shape[0] or _uint32(data, at + 12) != n:
        return MSG_GENERAL
    at += 16
    if n:
        at += -(at - 4) % 8
    if at + 8 * n > data.shape[0] or not grid_steady(grid, stamp, timeout):
        return MSG_GENERAL
    received = data[at:at + 8 * n].view(np.float64)
    for k in range(n):
        if not math.isfinite(received[k]):
            return MSG_GENERAL
    for k in range(n):   # into a writable array: plant_step's one compiled specialization
        u[k] = received[k]
    t = (now_ns - ctl[CTL_FIRST]) * 1e-9
    histogram_add(late_bins, late_sums, (now_ns - stamp) * 1e-9, low, per_decade)
    grid_take(grid, stamp)
    plant_step(G, info, cur, stk, rev, pcfg, pstate, 0, n, t, u, y)
    _put_stamp(output, stamp)
    values = output[output.shape[0] - 8 - 8 * n:output.shape[0] - 8].view(np.float64)
    for k in range(n):
        values[k] = y[k]
    return MSG_COMMAND
