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

A model may carry a reversible part ``R`` beside the hysteresis, ``y = H[u] +
R(u)``: a single-valued, non-decreasing function of the present input, piecewise
linear on ``m`` equal pieces of the input range (``m = 1``: a linear term), as
Preisach models of magnets and piezo stacks carry it.  It takes the share
``rho`` of the output range, the hysteresis the rest, so saturation still gives
the ends of ``y_range``; without it the model is the pure operator of eq. (3).

The evaluation runs in the compiled kernels of :mod:`.kernels`; a model is a
view on one row of a set of channel arrays (its own, or a bank's after
:func:`join`).  The Everett table of a density is built once per distinct
density (keyed by the SHA-1 digest of its weights) and shared read-only by
every model that uses it; a model's own state is its memory stack (bounded,
see :mod:`.kernels`) and present input and output.
"""

import hashlib
import math
import weakref
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import density, kernels
from .density import gaussian, load, uniform
from .kernels import (CUR_RISING, CUR_SLOPE, CUR_X, CUR_Y, INFO_CONTINUOUS, INFO_DEPTH,
                      INFO_MESH, INFO_PIECES, INFO_TABLE)
from .options import INITIAL_STATES, MODES

__all__ = ['PreisachModel', 'MODES', 'INITIAL_STATES', 'uniform', 'gaussian', 'load', 'join',
           'check_reversible']

_SNAPSHOT_FORMAT = 1


def _range(name, value):
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f'{name} must be two finite numbers with min < max, got {value!r}')
    return lo, hi


def check_reversible(reversible: ArrayLike | None) -> NDArray[np.floating] | None:
    """
    Check a reversible part; return its weights as a read-only array, or None for none.

    ``reversible`` lists the increments of ``R`` over ``m`` equal pieces of the
    input range as shares of the output range: each ``>= 0`` (``R`` is
    non-decreasing) and their sum, the reversible share ``rho``, below 1 (the
    hysteresis keeps some weight).  None, an empty list or all zeros: no
    reversible part.
    """
    if reversible is None:
        return None
    v = np.array(reversible, dtype=float).ravel()
    if not np.all(np.isfinite(v)):
        raise ValueError('reversible part must be finite numbers, got '
                         f'{np.asarray(reversible).tolist()}')
    if np.any(v < 0.0):
        j = int(np.argmax(v < 0.0))
        raise ValueError(f'reversible part decreases on piece {j} ({v[j]:g} < 0): R must be '
                         'non-decreasing, every piece >= 0')
    if not v.sum() < 1.0:
        raise ValueError(f'reversible share {v.sum():g} must be < 1 (the sum of the pieces; '
                         'the hysteresis carries the rest of the output range)')
    if not v.any():
        return None
    v.flags.writeable = False
    return v


class _Density:
    """Validated weights, digest, Everett table and slope bound of one distinct density."""

    _by_digest: 'weakref.WeakValueDictionary[str, _Density]' = weakref.WeakValueDictionary()
    _by_id: 'weakref.WeakValueDictionary[int, _Density]' = weakref.WeakValueDictionary()

    def __init__(self, w, digest):
        w.flags.writeable = False
        self.w, self.digest, self.n = w, digest, w.shape[0]
        self._table = None
        diag = np.diag(w)
        rows = w.sum(axis=1) + diag       # density along alpha = const at the cell top
        cols = w.sum(axis=0) + diag       # density along beta = const at the cell bottom
        self.unit_slope = float(2.0 * max(rows.max(), cols.max()) * 0.5 * self.n)

    @property
    def table(self):
        """Everett table ``G`` of shape ``(1, n + 1, n + 1)``, read-only, built on demand."""
        if self._table is None:
            self._table = kernels.tables(self.w)[None]
            self._table.flags.writeable = False
        return self._table

    def release(self):
        """Drop the table (a bank holds it stacked with others now)."""
        self._table = None

    @classmethod
    def of(cls, weights):
        """Return the shared density of ``weights`` (validated unless already shared)."""
        known = cls._by_id.get(id(weights))
        if known is not None and known.w is weights:
            return known
        w = density.validate(weights)
        digest = hashlib.sha1(w.tobytes()).hexdigest()
        found = cls._by_digest.get(digest)
        if found is None:
            found = cls._by_digest[digest] = cls(w, digest)
            cls._by_id[id(found.w)] = found
        return found


def join(models: Iterable['PreisachModel']) -> tuple[np.ndarray, ...]:
    """
    Move the models' memories into one set of channel arrays, row k for ``models[k]``.

    The distinct densities' tables are stacked once (not copied when all share
    one); every model becomes a view on its row, its memory unchanged.  Returns
    the arrays ``(G, info, cur, stk, rev)``.
    """
    models = list(models)
    n_max = max(m.n for m in models)
    m_max = max(m._info[m._k, INFO_PIECES] for m in models)
    slots: dict[str, _Density] = {}
    for m in models:
        slots.setdefault(m._density.digest, m._density)
    if len(slots) == 1 and models[0].n == n_max:
        table = models[0]._density.table
    else:
        table = np.zeros((len(slots), n_max + 1, n_max + 1))
        for d, dens in enumerate(slots.values()):
            table[d, :dens.n + 1, :dens.n + 1] = dens.table[0]
            dens.release()
        table.flags.writeable = False
    index = {digest: d for d, digest in enumerate(slots)}
    info, cur, stk, rev = kernels.channel_arrays(len(models), n_max, m_max)
    for k, m in enumerate(models):
        info[k] = m._info[m._k]
        info[k, INFO_TABLE] = index[m._density.digest]
        depth, pieces = info[k, INFO_DEPTH], info[k, INFO_PIECES]
        cur[k] = m._cur[m._k]
        stk[k, :depth] = m._stk[m._k, :depth]
        rev[k, :pieces + 1] = m._rev[m._k, :pieces + 1]
    for k, m in enumerate(models):
        m._bind(table, info, cur, stk, rev, k)
    return table, info, cur, stk, rev


class PreisachModel:
    """
    Scalar Preisach operator ``y = H[u]`` (eq. (3)) with a stack memory.

    Parameters
    ----------
    weights : array_like, shape (n, n)
        Hysteron weights ``weights[i, j]`` for ``alpha = c_i >= beta = c_j``; see
        :mod:`preisach_ff.core.density`.  They are validated and normalized.
    mode : {'discrete', 'continuous'}
        Relay hysterons (staircase output) or the C0 cell-uniform density.
    u_range, y_range : (float, float)
        Input domain and output range mapped onto ``[-1, 1]``.
    initial : {'negative', 'positive', 'demagnetized'}
        Initial memory: negative or positive saturation, or the AC-demagnetized
        state left by a decaying alternating input (``y = 0`` for symmetric
        densities).
    reversible : array_like, optional
        The reversible part ``R`` (see :func:`check_reversible`): increments
        over ``m`` equal pieces of ``u_range`` as shares of the output range.

    """

    def __init__(self, weights: ArrayLike, mode: str = 'discrete',
                 u_range: Sequence[float] = (-1.0, 1.0), y_range: Sequence[float] = (-1.0, 1.0),
                 initial: str = 'negative', reversible: ArrayLike | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        self._density = _Density.of(weights)
        self.mode = mode
        self.u_range = _range('u_range', u_range)
        self.y_range = _range('y_range', y_range)
        self.n = n = self._density.n
        u_lo, u_hi = self.u_range
        y_lo, y_hi = self.y_range
        self._u_sum, self._u_diff = u_lo + u_hi, u_hi - u_lo
        self._y_mid, self._y_half = 0.5 * (y_lo + y_hi), 0.5 * (y_hi - y_lo)
        self._unit_slope = self._density.unit_slope
        self.reversible = check_reversible(reversible)
        pieces = 0 if self.reversible is None else len(self.reversible)
        info, cur, stk, rev = kernels.channel_arrays(1, n, pieces)
        info[0, INFO_MESH], info[0, INFO_CONTINUOUS] = n, mode == 'continuous'
        info[0, INFO_PIECES] = pieces
        cur[0, CUR_SLOPE] = self._unit_slope
        unit = self._unit_slope
        if self.reversible is not None:
            share = float(self.reversible.sum())
            rev[0] = -share + 2.0 * np.r_[0.0, np.cumsum(self.reversible)]
            unit = (1.0 - share) * unit + float(self.reversible.max()) * pieces
            self._nodes = np.linspace(-1.0, 1.0, pieces + 1)
        self._max_slope = unit * self._y_half * 2.0 / self._u_diff
        self._bind(self._density.table, info, cur, stk, rev, 0)
        self.reset(initial)

    def _bind(self, table, info, cur, stk, rev, k):
        """Become the view on row k of the channel arrays (see :func:`join`)."""
        self._G, self._info, self._cur, self._stk, self._rev, self._k = (
            table, info, cur, stk, rev, k)
        self._arrays = (table, info, cur, stk, rev)
        self._args = (table, info, cur, stk, k)

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """Return the kernels' channel arrays ``(G, info, cur, stk, rev)`` it is a row of."""
        return self._arrays

    # ------------------------------------------------------------------ Everett function
    @property
    def weights(self) -> NDArray[np.floating]:
        """Return a read-only view of the normalized hysteron weights."""
        return self._density.w

    @property
    def digest(self) -> str:
        """SHA-1 digest of the normalized weights (identifies the density)."""
        return self._density.digest

    @property
    def reversible_share(self) -> float:
        """Share ``rho`` of the output range carried by the reversible part (0: none)."""
        return 0.0 if self.reversible is None else float(self.reversible.sum())

    def reversible_output(self, u: ArrayLike) -> NDArray[np.floating]:
        """Return the reversible part ``R(u)`` in output units (0 without one)."""
        x = np.clip(self._to_unit(np.asarray(u, dtype=float)), -1.0, 1.0)
        if self.reversible is None:
            return np.zeros_like(x)
        nodes = self._rev[self._k, :len(self.reversible) + 1]
        return self._y_half * np.interp(x, self._nodes, nodes)

    def everett(self, alpha: float, beta: float) -> float:
        """
        Everett function ``E(alpha, beta)`` in normalized coordinates.

        The density integrated over the triangle ``beta <= b <= a <= alpha`` of the
        Preisach plane (eq. (5)); ``E(1, -1) = 1`` and ``E = 0`` for ``alpha <= beta``.
        In discrete mode it is the total weight of the relays with
        ``beta <= beta_ij <= alpha_ij <= alpha``.
        """
        return kernels.everett(self._G, self._info, self._k, float(alpha), float(beta))

    # ------------------------------------------------------------------ scaling
    def _to_unit(self, u):
        return (2.0 * u - self._u_sum) / self._u_diff

    def _from_unit(self, x):
        return 0.5 * (x * self._u_diff + self._u_sum)

    def max_slope(self) -> float:
        """
        Largest ``dy/du`` of the model, ``A+`` of section IV (output per input unit).

        In continuous mode it is the Lipschitz constant of the operator; in discrete
        mode it bounds the staircase's mean slope over one cell (jump / cell width).
        A reversible part adds its steepest piece to the hysteresis' bound.
        """
        return self._max_slope

    # ------------------------------------------------------------------ memory
    def reset(self, initial: str = 'negative') -> float:
        """Reset the memory to saturation or to the demagnetized state; return ``y``."""
        if initial not in INITIAL_STATES:
            raise ValueError(f'initial must be one of {INITIAL_STATES}, got {initial!r}')
        self._saturate(1.0 if initial == 'positive' else -1.0)
        if initial == 'demagnetized':
            a = 1.0 - np.arange(1, (self.n + 1) // 2) * (2.0 / self.n)
            path = np.append(np.column_stack([a, -a]).ravel(), 0.0)
            kernels.run(*self._args, path, np.empty_like(path))
        return self.output

    def _saturate(self, x):
        self._apply(x, x, x < 0.0, [(x, x)])

    @property
    def input(self) -> float:
        """Return the last input ``u`` applied to the model."""
        return self._from_unit(self._cur[self._k, CUR_X])

    @property
    def output(self) -> float:
        """Return the present model output ``y``."""
        k = self._k
        return self._y_mid + self._y_half * kernels.output(self._info, self._rev, k,
                                                           self._cur[k, CUR_X],
                                                           self._cur[k, CUR_Y])

    @property
    def reversals(self) -> list[tuple[float, float]]:
        """Return the memory: alternating reversal points ``(u, y)``, oldest first."""
        k = self._k
        return [(self._from_unit(x),
                 self._y_mid + self._y_half * kernels.output(self._info, self._rev, k, x, y))
                for x, y in self._stk[k, :self._info[k, INFO_DEPTH]].tolist()]

    def snapshot(self) -> dict[str, Any]:
        """Return the memory as a plain JSON-serializable dict (normalized units)."""
        k = self._k
        cur = self._cur[k]
        return {'format': _SNAPSHOT_FORMAT, 'mode': self.mode, 'n': self.n,
                'density_sha1': self._density.digest, 'u': float(cur[CUR_X]),
                'y': float(cur[CUR_Y]), 'rising': bool(cur[CUR_RISING]),
                'reversals': self._stk[k, :self._info[k, INFO_DEPTH]].tolist(),
                **self._reversible_entry()}

    def _reversible_entry(self):
        """Return the snapshot's ``reversible`` entry (the pieces of R), none without R."""
        return {} if self.reversible is None else {'reversible': self.reversible.tolist()}

    def check_snapshot(self, state: Mapping[str, Any]
                       ) -> tuple[float, float, bool, NDArray[np.floating]]:
        """
        Check a :meth:`snapshot` against this model; return the parsed memory.

        Raises ``ValueError`` with the reason when it is not a snapshot, belongs
        to a model with another mesh, mode, density (SHA-1 digest of the
        weights) or reversible part, or holds more reversal points than the memory's bound.
        """
        try:
            fmt, n, mode, digest = (state['format'], state['n'], state['mode'],
                                    state['density_sha1'])
            u, y, rising = float(state['u']), float(state['y']), bool(state['rising'])
            stack = np.array([(float(x), float(v)) for x, v in state['reversals']],
                             dtype=float).reshape(-1, 2)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f'not a PreisachModel snapshot: {err!r}') from None
        if fmt != _SNAPSHOT_FORMAT:
            raise ValueError(f'snapshot format {fmt!r} is not {_SNAPSHOT_FORMAT}')
        for what, theirs, ours in (('mesh', n, self.n), ('mode', mode, self.mode),
                                   ('density sha1', digest, self._density.digest),
                                   ('reversible part', state.get('reversible'),
                                    self._reversible_entry().get('reversible'))):
            if theirs != ours:
                raise ValueError('snapshot belongs to a model with another mesh, mode or '
                                 f'density: {what} {theirs!r}, the model has {ours!r}')
        values = np.append(stack.ravel(), (u, y))
        inside = np.abs(values) <= 1.0 + 1e-12     # (to rounding: a sum may be 1 + 4e-16)
        if not len(stack) or not np.all(np.isfinite(values) & inside):
            raise ValueError('snapshot holds values outside the normalized plane [-1, 1]')
        if len(stack) > self.n + kernels.EXTRA_DEPTH:
            raise ValueError(f'snapshot holds {len(stack)} reversal points, more than the '
                             f'memory bound {self.n + kernels.EXTRA_DEPTH}')
        return u, y, rising, stack

    def take_memory(self, other: 'PreisachModel') -> float:
        """
        Take over the memory of ``other`` (another density, mesh, mode or range); return ``y``.

        The memory is the sequence of dominant input extrema (the staircase ``L``
        of eq. (3)), which does not depend on the density: this model is put in
        the saturation ``other`` started from and driven through ``other``'s
        reversal points and its present input, in input units (beyond this
        model's ``u_range`` an extremum saturates it), so its memory is the same
        staircase and its output ``y = H[u]`` its own value for it.
        """
        k = other._k
        stack = other._stk[k, :other._info[k, INFO_DEPTH], 0]
        path = [other._from_unit(x) for x in stack[1:].tolist()] + [other.input]
        self._saturate(1.0 if stack[0] > 0.0 else -1.0)
        xs = np.clip(self._to_unit(np.asarray(path, dtype=float)), -1.0, 1.0)
        kernels.run(*self._args, xs, np.empty_like(xs))
        return self.output

    def restore(self, state: Mapping[str, Any]) -> None:
        """Restore a memory taken by :meth:`snapshot` of a model with the same density."""
        self.restore_checked(self.check_snapshot(state))

    def restore_checked(self, parsed: tuple[float, float, bool, NDArray[np.floating]]) -> None:
        """Restore the memory that :meth:`check_snapshot` returned (no checks)."""
        self._apply(*parsed)

    def _apply(self, u, y, rising, stack):
        """Set the present input ``u``, output ``y``, direction and the memory ``stack``."""
        k = self._k
        self._cur[k, CUR_X], self._cur[k, CUR_Y], self._cur[k, CUR_RISING] = u, y, rising
        self._stk[k, :len(stack)] = stack
        self._info[k, INFO_DEPTH] = len(stack)

    # ------------------------------------------------------------------ evaluation
    def step(self, u: float) -> float:
        """
        Apply the next input sample and return the output ``y = H[u]`` (eq. (3)).

        Raises ``ValueError`` for NaN or infinite input and then leaves the memory as
        it was.  Inputs beyond ``u_range`` saturate.
        """
        x = self._to_unit(u)
        if not math.isfinite(x):
            raise ValueError(f'Preisach input must be finite, got {u!r}')
        y = kernels.step(*self._args, x)
        if self.reversible is not None:
            y = kernels.output(self._info, self._rev, self._k, x, y)
        return self._y_mid + self._y_half * y

    def run(self, u: ArrayLike) -> NDArray[np.floating]:
        """Apply an input sequence; return the array of outputs (memory carries on)."""
        u = np.asarray(u, dtype=float).ravel()
        if not np.all(np.isfinite(u)):
            raise ValueError('Preisach input must be finite; the sequence holds NaN or Inf')
        x = (2.0 * u - self._u_sum) / self._u_diff
        out = np.empty_like(x)
        kernels.run(*self._args, x, out)
        if self.reversible is not None:
            out *= 1.0 - self.reversible_share
            return self._y_mid + self._y_half * out + self.reversible_output(u)
        return self._y_mid + self._y_half * out

    def normalize(self) -> tuple[float, float, float, float]:
        """
        Return the affine maps ``(u_mid, u_half, y_mid, y_half)`` onto the plane.

        ``u = u_mid + u_half x`` and ``y = y_mid + y_half Y`` with ``x, Y`` in
        ``[-1, 1]`` (section III's scaling).
        """
        return 0.5 * self._u_sum, 0.5 * self._u_diff, self._y_mid, self._y_half

    def step_normalized(self, x: float) -> float:
        """
        Apply a normalized input ``x`` and return the normalized output (eq. (3)).

        No validation, the caller keeps ``x`` finite; see :meth:`normalize` for
        the affine maps.  The output includes the reversible part.
        """
        x = float(x)
        return kernels.output(self._info, self._rev, self._k, x, kernels.step(*self._args, x))

    # ------------------------------------------------------------------ branch solver
    def solve_normalized(self, a: float, c: float, d: float, lo: float = -1.0,
                         hi: float = 1.0) -> float:
        """
        Solve ``a x + c Y(x) = d`` on the normalized plane, ``lo <= x <= hi``.

        ``Y(x)`` is the output the model would give if the input moved from its
        present value to ``x`` (with the wiping-out property); the memory is not
        changed.  For ``a >= 0``, ``c >= 0`` the left side is non-decreasing in
        ``x``, so the root is unique: ``a = 1``, ``c = dt K y_half / u_half`` is the
        backward-Euler step of the control law (7), ``a = 0``, ``c = 1`` the exact
        inverse ``H^-1`` on the present branch.  The branches are walked cell by
        cell (a quadratic per cell in continuous mode); in discrete mode a root on
        a relay jump is the jump's input.  ``Y`` includes the reversible part (one
        solve per piece of it that the root lies beyond).  No validation.
        """
        return kernels.solve_output(self._G, self._info, self._cur, self._stk, self._rev,
                                    self._k, float(a), float(c), float(d), float(lo), float(hi))
