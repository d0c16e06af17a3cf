"""
Preisach hysteresis operator on a discrete (beta, alpha) mesh (paper section III).

The operator ``y = H[u]`` of eq. (3) is evaluated through its memory, the
staircase interface ``L`` between ``P+`` and ``P-``, kept as a stack of
alternating input extrema (reversal points) with the wiping-out property, and
through the Everett function ``E(alpha, beta)``, the density integrated over the
triangle ``beta <= b <= a <= alpha``.  Along a monotone branch that starts at the
reversal point ``(x, y_x)`` the output is, by eqs. (4)-(6),

    y = y_x + 2 E(u, x)   (u rising from a minimum x),
    y = y_x - 2 E(x, u)   (u falling from a maximum x),

so one input step costs O(1) amortized, whatever the number of hysterons.

Two evaluation modes share this memory:

``discrete``
    Every hysteron is the relay of the paper, switching up at ``u >= alpha`` and
    down at ``u <= beta``; the output is a staircase (exactly the sum of all relays).
``continuous``
    The weight of each mesh cell is spread uniformly over the cell's part of the
    half-plane ``alpha >= beta``; the output is a continuous, piecewise-quadratic,
    Lipschitz function of the input path: the C0 ``y*`` interpolator that the
    paper's discussion (section VI) asks for.

Inputs and outputs are mapped affinely from ``u_range`` and ``y_range`` onto the
normalized plane ``[-1, 1]`` (section III); the memory is kept normalized.
"""

import hashlib
import math

import numpy as np

from . import density
from .density import gaussian, load, uniform

__all__ = ['PreisachModel', 'MODES', 'INITIAL_STATES', 'uniform', 'gaussian', 'load']

MODES = ('discrete', 'continuous')
INITIAL_STATES = ('negative', 'positive', 'demagnetized')
_SNAPSHOT_FORMAT = 1


def _range(name, value):
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f'{name} must be two finite numbers with min < max, got {value!r}')
    return lo, hi


class PreisachModel:
    """
    Scalar Preisach operator ``y = H[u]`` (eq. (3)) with a stack memory.

    Parameters
    ----------
    weights : array_like, shape (n, n)
        Hysteron weights ``weights[i, j]`` for ``alpha = c_i >= beta = c_j``; see
        :mod:`preisach_ff.density`.  They are validated and normalized.
    mode : {'discrete', 'continuous'}
        Relay hysterons (staircase output) or the C0 cell-uniform density.
    u_range, y_range : (float, float)
        Input domain and output range mapped onto ``[-1, 1]``.
    initial : {'negative', 'positive', 'demagnetized'}
        Initial memory: negative or positive saturation, or the AC-demagnetized
        state left by a decaying alternating input (``y = 0`` for symmetric
        densities).

    """

    def __init__(self, weights, mode='discrete', u_range=(-1.0, 1.0), y_range=(-1.0, 1.0),
                 initial='negative'):
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        w = density.validate(weights)
        self._weights = w
        self._digest = hashlib.sha1(w.tobytes()).hexdigest()
        self.mode = mode
        self.u_range = _range('u_range', u_range)
        self.y_range = _range('y_range', y_range)
        n = w.shape[0]
        self.n = n
        self._half_n = 0.5 * n
        self._c = density.centers(n).tolist()
        self._e = density.edges(n).tolist()
        # _g[hi][lo] = sum of w[i, j] over lo <= j <= i < hi (eq. (5) on mesh cells).
        suffix = np.zeros((n, n + 1))
        suffix[:, :n] = np.cumsum(w[:, ::-1], axis=1)[:, ::-1]
        g = np.zeros((n + 1, n + 1))
        g[1:] = np.cumsum(suffix, axis=0)
        self._g = g.tolist()
        # _row[p][j] = sum_{j' < j} w[p, j'];  _col[q][i] = sum_{i' < i} w[i', q].
        self._row = np.hstack([np.zeros((n, 1)), np.cumsum(w, axis=1)]).tolist()
        self._col = np.hstack([np.zeros((n, 1)), np.cumsum(w.T, axis=1)]).tolist()
        self._w = w.tolist()
        if mode == 'discrete':
            self._everett, self._rise, self._fall = (
                self._everett_discrete, self._rise_discrete, self._fall_discrete)
        else:
            self._everett = self._rise = self._fall = self._everett_continuous
        u_lo, u_hi = self.u_range
        y_lo, y_hi = self.y_range
        self._u_sum, self._u_diff = u_lo + u_hi, u_hi - u_lo
        self._y_mid, self._y_half = 0.5 * (y_lo + y_hi), 0.5 * (y_hi - y_lo)
        diag = np.diag(w)
        rows = w.sum(axis=1) + diag       # density along alpha = const at the cell top
        cols = w.sum(axis=0) + diag       # density along beta = const at the cell bottom
        self._unit_slope = 2.0 * max(rows.max(), cols.max()) * self._half_n
        self._max_slope = self._unit_slope * self._y_half * 2.0 / self._u_diff
        self.reset(initial)

    # ------------------------------------------------------------------ Everett function
    @property
    def weights(self):
        """Return a read-only view of the normalized hysteron weights."""
        view = self._weights.view()
        view.flags.writeable = False
        return view

    def everett(self, alpha, beta):
        """
        Everett function ``E(alpha, beta)`` in normalized coordinates.

        The density integrated over the triangle ``beta <= b <= a <= alpha`` of the
        Preisach plane (eq. (5)); ``E(1, -1) = 1`` and ``E = 0`` for ``alpha <= beta``.
        In discrete mode it is the total weight of the relays with
        ``beta <= beta_ij <= alpha_ij <= alpha``.
        """
        alpha = min(max(float(alpha), -1.0), 1.0)
        beta = min(max(float(beta), -1.0), 1.0)
        if not alpha > beta:
            return 0.0
        return self._everett(alpha, beta)

    def _count_le(self, x):
        """Count the thresholds ``c_k <= x``, in O(1)."""
        c, n = self._c, self.n
        k = min(max(int(math.floor((x + 1.0) * self._half_n + 0.5)), 0), n)
        while k < n and c[k] <= x:
            k += 1
        while k > 0 and c[k - 1] > x:
            k -= 1
        return k

    def _count_lt(self, x):
        """Count the thresholds ``c_k < x``, in O(1)."""
        c, n = self._c, self.n
        k = min(max(int(math.ceil((x + 1.0) * self._half_n - 0.5)), 0), n)
        while k < n and c[k] < x:
            k += 1
        while k > 0 and c[k - 1] >= x:
            k -= 1
        return k

    def _everett_discrete(self, alpha, beta):
        return self._g[self._count_le(alpha)][self._count_lt(beta)]

    def _tie(self, k, x):
        """
        Weight of the diagonal relay ``alpha = beta = c_k`` when ``x == c_k``.

        At ``u = alpha = beta`` both switching rules of a relay hold; ``u >= alpha``
        takes precedence, so such a relay is up and neither rises from nor falls to x.
        """
        return self._w[k][k] if k < self.n and self._c[k] == x else 0.0

    def _rise_discrete(self, x, origin):
        """Weight switched up by rising from the minimum origin to x."""
        b = self._count_lt(origin)
        return self._g[self._count_le(x)][b] - self._tie(b, origin)

    def _fall_discrete(self, origin, x):
        """Weight switched down by falling from the maximum origin to x."""
        b = self._count_lt(x)
        a = self._count_le(origin)
        return self._g[a][b] - self._tie(b, x) if b < a else 0.0

    def _cell(self, x):
        """Cell index and fraction of ``x`` in ``[-1, 1]``, ``x = e_k + f h``."""
        z = (x + 1.0) * self._half_n
        k = min(int(z), self.n - 1)
        return k, z - k

    def _everett_cells(self, p, s, q, t):
        """
        Continuous-mode Everett function for ``alpha`` in cell p, ``beta`` in cell q.

        ``s`` and ``t`` are the fractions of alpha and beta inside their cells.  The
        value is a polynomial of degree two in ``s`` and in ``t`` (cell-uniform density).
        """
        w = self._w
        if p == q:
            return (s - t) * (s - t) * w[p][p]
        u = 1.0 - t
        row, col = self._row[p], self._col[q]
        return (self._g[p][q + 1] + s * (row[p] - row[q + 1]) + u * (col[p] - col[q + 1])
                + s * u * w[p][q] + s * s * w[p][p] + u * u * w[q][q])

    def _everett_continuous(self, alpha, beta):
        p, s = self._cell(alpha)
        q, t = self._cell(beta)
        return self._everett_cells(p, s, q, t)

    # ------------------------------------------------------------------ scaling
    def _to_unit(self, u):
        return (2.0 * u - self._u_sum) / self._u_diff

    def _from_unit(self, x):
        return 0.5 * (x * self._u_diff + self._u_sum)

    def max_slope(self):
        """
        Largest ``dy/du`` of the model, ``A+`` of section IV (output per input unit).

        In continuous mode it is the Lipschitz constant of the operator; in discrete
        mode it bounds the staircase's mean slope over one cell (jump / cell width).
        """
        return self._max_slope

    # ------------------------------------------------------------------ memory
    def reset(self, initial='negative'):
        """Reset the memory to saturation or to the demagnetized state; return ``y``."""
        if initial not in INITIAL_STATES:
            raise ValueError(f'initial must be one of {INITIAL_STATES}, got {initial!r}')
        if initial == 'positive':
            self._saturate(1.0)
        else:
            self._saturate(-1.0)
        if initial == 'demagnetized':
            h = 2.0 / self.n
            for k in range(1, (self.n + 1) // 2):
                a = 1.0 - k * h
                self.step_normalized(a)
                self.step_normalized(-a)
            self.step_normalized(0.0)
        return self.output

    def _saturate(self, x):
        self._u, self._y = x, x
        self._stack = [(x, x)]
        self._rising = x < 0.0

    @property
    def input(self):
        """Return the last input ``u`` applied to the model."""
        return self._from_unit(self._u)

    @property
    def output(self):
        """Return the present model output ``y``."""
        return self._y_mid + self._y_half * self._y

    @property
    def reversals(self):
        """Return the memory: alternating reversal points ``(u, y)``, oldest first."""
        return [(self._from_unit(x), self._y_mid + self._y_half * y) for x, y in self._stack]

    def snapshot(self):
        """Return the memory as a plain JSON-serializable dict (normalized units)."""
        return {'format': _SNAPSHOT_FORMAT, 'mode': self.mode, 'n': self.n,
                'density_sha1': self._digest, 'u': self._u, 'y': self._y,
                'rising': self._rising, 'reversals': [list(p) for p in self._stack]}

    def restore(self, state):
        """Restore a memory taken by :meth:`snapshot` of a model with the same density."""
        try:
            ok = (state['format'] == _SNAPSHOT_FORMAT and state['n'] == self.n
                  and state['mode'] == self.mode and state['density_sha1'] == self._digest)
            u, y, rising = float(state['u']), float(state['y']), bool(state['rising'])
            stack = [(float(x), float(v)) for x, v in state['reversals']]
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f'not a PreisachModel snapshot: {err!r}') from None
        if not ok:
            raise ValueError('snapshot belongs to a model with another mesh, mode or density')
        values = [u, y] + [v for point in stack for v in point]
        if not stack or not all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in values):
            raise ValueError('snapshot holds values outside the normalized plane [-1, 1]')
        self._u, self._y, self._rising, self._stack = u, y, rising, stack

    # ------------------------------------------------------------------ evaluation
    def step(self, u):
        """
        Apply the next input sample and return the output ``y = H[u]`` (eq. (3)).

        Raises ``ValueError`` for NaN or infinite input and then leaves the memory as
        it was.  Inputs beyond ``u_range`` saturate.
        """
        x = self._to_unit(u)
        if not math.isfinite(x):
            raise ValueError(f'Preisach input must be finite, got {u!r}')
        return self._y_mid + self._y_half * self.step_normalized(x)

    def run(self, u):
        """Apply an input sequence; return the array of outputs (memory carries on)."""
        u = np.asarray(u, dtype=float).ravel()
        if not np.all(np.isfinite(u)):
            raise ValueError('Preisach input must be finite; the sequence holds NaN or Inf')
        step = self.step_normalized
        x = (2.0 * u - self._u_sum) / self._u_diff
        return self._y_mid + self._y_half * np.array([step(v) for v in x.tolist()])

    def normalize(self):
        """
        Return the affine maps ``(u_mid, u_half, y_mid, y_half)`` onto the plane.

        ``u = u_mid + u_half x`` and ``y = y_mid + y_half Y`` with ``x, Y`` in
        ``[-1, 1]`` (section III's scaling).
        """
        return 0.5 * self._u_sum, 0.5 * self._u_diff, self._y_mid, self._y_half

    def step_normalized(self, x):
        """
        Apply a normalized input ``x`` and return the normalized output (eq. (3)).

        The integrators' hot path: no validation, the caller keeps ``x`` finite;
        see :meth:`normalize` for the affine maps.
        """
        if x == self._u:
            return self._y
        if x >= 1.0 or x <= -1.0:
            self._saturate(1.0 if x > 0.0 else -1.0)
            return self._y
        stack = self._stack
        rising = x > self._u
        if rising != self._rising:
            stack.append((self._u, self._y))
            self._rising = rising
        if rising:
            while len(stack) > 1 and x >= stack[-2][0]:
                del stack[-2:]
            origin, y0 = stack[-1]
            y = y0 + 2.0 * self._rise(x, origin)
        else:
            while len(stack) > 1 and x <= stack[-2][0]:
                del stack[-2:]
            origin, y0 = stack[-1]
            y = y0 - 2.0 * self._fall(origin, x)
        self._u, self._y = x, y
        return y

    # ------------------------------------------------------------------ branch solver
    def solve_normalized(self, a, c, d, lo=-1.0, hi=1.0):
        """
        Solve ``a x + c Y(x) = d`` on the normalized plane, ``lo <= x <= hi``.

        ``Y(x)`` is the output the model would give if the input moved from its
        present value to ``x`` (with the wiping-out property); the memory is not
        changed.  For ``a >= 0``, ``c >= 0`` the left side is non-decreasing in
        ``x``, so the root is unique: ``a = 1``, ``c = dt K y_half / u_half`` is the
        backward-Euler step of the control law (7), ``a = 0``, ``c = 1`` the exact
        inverse ``H^-1`` on the present branch.  The branches are walked cell by
        cell (a quadratic per cell in continuous mode); in discrete mode a root on
        a relay jump is the jump's input.  No validation: the integrators' hot path.
        """
        return min(max(self._solve_walk(a, c, d, lo, hi), lo), hi)

    def _solve_walk(self, a, c, d, lo, hi):
        x = self._u
        f0 = a * x + c * self._y
        if f0 == d:
            return x
        rising = f0 < d
        end = hi if rising else lo
        if (end <= x) if rising else (end >= x):
            return end
        stack = self._stack
        if rising == self._rising:
            (origin, y0), bound_at = stack[-1], len(stack) - 2
        else:   # a reversal at the present input, pushed virtually
            origin, y0, bound_at = x, self._y, len(stack) - 1
        if self.mode == 'discrete':
            branch = self._branch_discrete
        else:
            branch = self._branch_continuous
            # |dy/dx| <= S bounds the root away from x: skip the cells before it.
            x = x + (d - f0) / (a + c * self._unit_slope)
        while True:
            bound, y_bound = stack[bound_at] if bound_at >= 0 else (end, None)
            limit = min(bound, end) if rising else max(bound, end)
            if (x >= limit) if rising else (x <= limit):
                x = limit
            else:
                x, found = branch(rising, x, limit, origin, y0, a, c, d)
                if found:
                    return x
            if x != bound or bound_at < 1:
                return x
            origin, y0 = stack[bound_at - 1]
            bound_at -= 2
            if self.mode != 'discrete':
                x = x + (d - a * x - c * y_bound) / (a + c * self._unit_slope)

    def _branch_discrete(self, rising, x, limit, origin, y0, a, c, d):
        """Solve on one discrete branch: the output is constant between thresholds."""
        g, th, n = self._g, self._c, self.n
        if rising:
            b = self._count_lt(origin)
            tie = self._tie(b, origin)
            k = self._count_le(x)
            while True:
                x_end = min(th[k], limit) if k < n else limit
                cy = c * (y0 + 2.0 * (g[k][b] - tie))
                if a * x_end + cy >= d:
                    return (min(max((d - cy) / a, x), x_end) if a else x), True
                if x_end >= limit:
                    return limit, False
                x, k = x_end, k + 1
        top = self._count_le(origin)
        k = self._count_lt(x)
        while True:
            x_end = max(th[k - 1], limit) if k > 0 else limit
            cy = c * (y0 - 2.0 * g[top][k])
            if a * x_end + cy <= d:
                return (max(min((d - cy) / a, x), x_end) if a else x), True
            if x_end <= limit:
                return limit, False
            x, k = x_end, k - 1

    def _branch_continuous(self, rising, x, limit, origin, y0, a, c, d):
        """
        Solve on one continuous branch, cell by cell.

        In a cell the Everett function is ``A + B s + C s^2`` in the moving
        coordinate's fraction ``s`` (see :meth:`_everett_cells`), so the root of
        ``a x + c y = d`` is that of a quadratic.
        """
        e, h, g, w = self._e, 2.0 / self.n, self._g, self._w
        if rising:
            q, t = self._cell(origin)
            tq = 1.0 - t
            col = self._col[q]
            p, s = self._cell(x)
            while True:
                x_end = min(e[p + 1], limit)
                s_end = (x_end - e[p]) / h
                if p == q:
                    wpp = w[p][p]
                    k0, k1, k2 = t * t * wpp, -2.0 * t * wpp, wpp
                else:
                    row = self._row[p]
                    k0 = g[p][q + 1] + tq * (col[p] - col[q + 1]) + tq * tq * w[q][q]
                    k1, k2 = row[p] - row[q + 1] + tq * w[p][q], w[p][p]
                if a * x_end + c * (y0 + 2.0 * (k0 + s_end * (k1 + s_end * k2))) >= d:
                    sig = _quadratic_root(2.0 * c * k2, a * h + 2.0 * c * k1,
                                          a * e[p] + c * (y0 + 2.0 * k0) - d, s, s_end)
                    return e[p] + sig * h, True
                if x_end >= limit:
                    return limit, False
                x, p, s = x_end, p + 1, 0.0
        p, s = self._cell(origin)
        row = self._row[p]
        q, t = self._cell(x)
        if t <= 0.0 and q > 0:
            q, t = q - 1, 1.0
        tau = 1.0 - t
        while True:
            x_end = max(e[q], limit)
            tau_end = (e[q + 1] - x_end) / h
            if p == q:
                wqq = w[q][q]
                k0, k1, k2 = (s - 1.0) * (s - 1.0) * wqq, 2.0 * (s - 1.0) * wqq, wqq
            else:
                col = self._col[q]
                k0 = g[p][q + 1] + s * (row[p] - row[q + 1]) + s * s * w[p][p]
                k1, k2 = col[p] - col[q + 1] + s * w[p][q], w[q][q]
            if a * x_end + c * (y0 - 2.0 * (k0 + tau_end * (k1 + tau_end * k2))) <= d:
                sig = _quadratic_root(-2.0 * c * k2, -a * h - 2.0 * c * k1,
                                      a * e[q + 1] + c * (y0 - 2.0 * k0) - d, tau, tau_end)
                return e[q + 1] - sig * h, True
            if x_end <= limit:
                return limit, False
            x, q, tau = x_end, q - 1, 0.0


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
