"""
A recursive estimate of a Preisach model: exponentially weighted normal equations (ROS-free).

The identification's least squares (:mod:`preisach_ff.core.identification`)
is linear in the weights once the memory path is known, so what a block of
samples teaches is its normal equations (``problem._normal``: the Gram
matrix, right-hand side and the sums that eliminate the free offset).
:class:`RecursiveEstimate` keeps their exponentially weighted sum,

    N_k = exp(-dt_k / forgetting_time) N_{k-1} + N(block k),

the design rows of each block built from the memory the blocks before it left
(its reversal points prepend the block, :func:`walk`), and solves the
non-negative fit (``nnls_gram``, through ``problem.Problem``) with the penalty
toward an anchor model, ``mu |theta - theta_anchor|^2``, ``mu`` relative to the
mean diagonal of ``N`` (``Problem.system``).  The anchor is the model that runs:

- a cell the run has never switched has no column in ``N``: it keeps the anchor,
  i.e. the prior (the model running when the identifier started);
- a cell switched long ago has a column ``exp(-age / forgetting_time)`` as
  heavy as the newest ones: the penalty outweighs it, so it goes to the running
  model -- which is what the newest data said about it when a candidate was
  last swapped in -- and never toward zero (a plain forgetting least squares
  would let those cells go wherever the non-negativity pushes them);
- a cell the newest data switch follows them.

What the data ask of the anchor is carried smoothly: every candidate's reversible
part deviates from the anchor's smoothly from piece to piece
(:data:`REVERSIBLE_SMOOTHNESS`), and one candidate per :data:`SMOOTHNESS` weight
has the cells' deviation smooth too, so a correction the samples ask at some
memory states (a step sequence's set points, a slow tone's turning points) reaches
the neighbouring cells and the states not visited yet (on the step sequence after
its change, the worst error on each next 5 s the estimate had not seen, over the
second half of the run: 2.2e-2 without, 1.3e-2 with; the after-change model's
0.8-1.5e-2).

Why a forgetting time and not a window: a window of 20 s at 1 kHz holds 20000
samples and forgets everything older at once; the reference visits part of the
plane only every few tens of seconds, so each window's fit is half-informed
there.  The weighted sum keeps ``forgetting_time`` s (default 60 s: a drift of
minutes is followed within a minute and a half; the data of the 40 s before are
still e^-0.67 = 0.5 as heavy) in ``(u + 1)^2`` numbers for ``u`` unknowns,
whatever the rate: at mesh 40 (820 cells + 40 pieces) 5.9 MB, at mesh 20 0.42
MB.  Folding a block costs what one block of the identification does: 5 s at 1
kHz, mesh 40, 0.23 s of a core; mesh 20, 0.04 s (this machine).

:func:`secant_slopes` gives a model's slope just after each reversal of a path
(the secant from the reversal point): where it is near zero the loop's
integrator races (the command step is about the reference step over it), so a
candidate whose slope is far below the running model's there makes the command
rougher (:func:`rougher`).
"""

import functools
import math
from typing import cast, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import density
from ..preisach import PreisachModel
from .prior import Model, Prior
from .problem import _Normal, _normal, Problem
from .rows import (_walk, Design, design, embed, IdentificationError, reversible_columns,
                   reversible_smoothness, smoothness)

__all__ = ['RecursiveEstimate', 'walk', 'initial_memory', 'secant_slopes', 'rougher',
           'PENALTIES', 'SMOOTHNESS', 'REVERSIBLE_SMOOTHNESS', 'REVERSIBLE_FLOOR',
           'ROUGH_RATIO', 'CHANGE_RATIO', 'predict']

#: Relative weights of the penalty toward the anchor tried at each solve: the candidate is
#: the one whose RMS on the newest (not yet folded) samples is the lowest (with 1e-3 the
#: lowest, the drift scenario's worst error 80 s after the change was 1.8x the after-change
#: model's; with 1e-5, 0.75x).
PENALTIES = (1e-5, 1e-3, 1e-1)
#: Relative weights of a smoothness penalty on the cells' deviation from the anchor,
#: ``mu |L (v - v_anchor)|^2`` (``L`` the first differences of neighbouring cells), each
#: tried with the smallest penalty toward the anchor: where the samples inform only some
#: memory states (a step sequence's set points, a slow tone's turning points) the
#: correction the data ask of the anchor is carried smoothly to the neighbouring cells
#: instead of only to those switched.  Two weights: on the piezo two-tone's first 90 s after
#: its change, 1.0 gave the worst error 7.3e-3 in sample and 7.6e-3 on the next 20 s, 0.1
#: 8.1e-3 and 8.5e-3 (the after-change model 6.9e-3, 6.8e-3); the identifier picks the
#: one whose record out of sample is the better.
SMOOTHNESS = (0.1, 1.0)
#: The least relative weight of the penalty of the reversible part's pieces toward the
#: anchor's.  At 0.1 the pieces stayed at the anchor's whatever the data said (the piezo
#: warming up, R 0.1 -> 0.2: its candidates' R 0.10, the diagonal cells taking the slope,
#: the command step 1.34x the after-change model's); with the pieces smooth
#: (:data:`REVERSIBLE_SMOOTHNESS`) and floored (:data:`REVERSIBLE_FLOOR`) they no longer
#: go to zero where the data hardly tell them from the diagonal cells, and at 1e-5 the
#: same fit has R 0.1995 (and the step sequence's, R 0.1 -> 0.05, 0.049).
REVERSIBLE_PENALTY = 1e-5
#: The reversible part's pieces of a candidate are at least this share of the running
#: model's: the slope just after a reversal, where the density adds nothing yet, is the
#: reversible part's, so a candidate can at most halve it per swap (a step sequence's and
#: a random walk's candidates, at 1/50 of the running model's error, had no slope there
#: and were refused as rougher for 90 s).
REVERSIBLE_FLOOR = 0.5
#: Relative weight of the smoothness penalty on the reversible part's deviation from the
#: anchor's, piece to piece, in every candidate: the pieces at the ends of the input range
#: (a slow tone's turning points, visited once a period) follow the correction the data
#: ask of the others instead of staying at the floor, where the slope after a reversal
#: -- the reversible part's alone -- is low and the command steps (the piezo two-tone's
#: largest command step 1.39x the after-change model's, at its lowest reversal).
REVERSIBLE_SMOOTHNESS = 1.0
#: A fold whose residual is this many times the usual one is a change of the actuator.
CHANGE_RATIO = 3.0
#: A candidate is rougher when its secant slope after a reversal is below this share of
#: both the running model's and the measured one at some sample (:func:`rougher`).
ROUGH_RATIO = 0.5
#: ... at more than this share of the samples just after reversals.
ROUGH_SHARE = 0.02

Floats = NDArray[np.float64]


def initial_memory(initial: str) -> list[float]:
    """Return the normalized memory prefix (reversal points, then the input) of a start."""
    model = PreisachModel(np.ones((1, 1)), mode='continuous', initial=initial)
    return [float(u) for u, _ in model.reversals] + [float(model.input)]


def walk(prefix: Sequence[float], x: ArrayLike) -> list[float]:
    """
    Return the memory prefix after the normalized path ``x``, from the memory ``prefix``.

    The prefix is the stack of reversal points still in effect, then the last
    input: the path that drives a model from negative saturation into that
    memory (the staircase does not depend on the density).
    """
    path = np.r_[np.asarray(prefix, float), np.clip(np.asarray(x, float), -1.0, 1.0)]
    segments, owner, _, _, _ = _walk(path)
    return [float(v) for v in segments[owner[-1]]] + [float(path[-1])]


@functools.lru_cache(maxsize=4)
def _smoothness(n):
    """Return ``(flat index, value, trace)`` of ``L^T L`` on the cells of mesh ``n``."""
    L = smoothness(n)
    LtL = (L.T @ L).tocoo()
    LtL.sum_duplicates()
    cells = n * (n + 1) // 2
    return LtL.row * (cells + n) + LtL.col, LtL.data, float(LtL.diagonal().sum())


class _Mesh:
    """The mesh a :class:`Problem` needs of a design (its normal equations are given)."""

    def __init__(self, n):
        self.n = n


class RecursiveEstimate:
    """
    Exponentially weighted normal equations of one channel and their fit (module docstring).

    Parameters
    ----------
    prior : Prior
        The model running when the estimate starts (its ranges and mode are the estimate's).
    forgetting_time : float
        Seconds in which the weight of a sample falls to 1/e.
    mesh : int, optional
        The estimate's mesh (default the prior's); candidates are resampled onto the prior's.
    initial : str
        The initial memory of the channel (``initial_state``).

    """

    def __init__(self, prior: Prior, forgetting_time: float, mesh: int | None = None,
                 initial: str = 'negative') -> None:
        if not forgetting_time > 0.0:
            raise ValueError(f'forgetting_time must be > 0, got {forgetting_time!r}')
        self.prior = prior
        self.mesh = int(mesh or prior.mesh)
        self.forgetting_time = float(forgetting_time)
        self.cells = self.mesh * (self.mesh + 1) // 2
        size = self.cells + self.mesh
        self.normal = _Normal(np.zeros((size, size)), np.zeros(size), np.zeros(size), 0, 0.0)
        self.memory = initial_memory(initial)
        self.t: float | None = None
        self.samples = 0
        self.free: NDArray[np.bool_] | None = None
        self.anchor_model: Model = prior
        self.usual: float | None = None
        self.changes = 0
        self.changed_by = 1.0
        self.change_t = -math.inf
        self._suspect: tuple[float, float] | None = None

    def x(self, u: ArrayLike) -> Floats:
        """Return the inputs ``u`` normalized onto [-1, 1] by the prior's input range."""
        lo, hi = self.prior.input_range
        return np.clip((2.0 * np.asarray(u, float) - (lo + hi)) / (hi - lo), -1.0, 1.0)

    def fold(self, t: ArrayLike, u: ArrayLike, y: ArrayLike,
             residual: float | None = None) -> bool:
        """
        Add the samples ``(t, u, y)`` (time order, after those folded before).

        A sample whose ``y`` is NaN is a point of the path only (its memory: a
        decimated path's extremes), no row of the normal equations.

        ``residual`` is the RMS of what the estimate (before these samples)
        mispredicted of them.  Above :data:`CHANGE_RATIO` times its usual value
        (the exponential mean of the residuals that were not) in two folds in a
        row, the actuator has changed: the samples before this block (the first
        of the two blocks too: it holds samples of the old actuator) count
        ``(usual / residual)^8`` less, ``residual`` the lesser of the two, so their
        misfit weighs ``(usual / residual)^6`` of the usual one (without it, 2 %
        of the weight left 60 s after a change that misfits 100 times more still
        decides the fit).  One block alone is not a change: a reference that
        reaches a memory state the estimate has not seen yet (a step sequence's
        new set point) misses by as much, and discounting then threw away what
        the estimate knew (the step sequence's model before the change 5x worse
        at the next set points).
        Returns whether a change was taken (``change_t``: the first sample of the
        first block, ``changed_by``: its residual over the usual).
        """
        t, x, y = np.asarray(t, float), self.x(u), np.asarray(y, float)
        if not len(t):
            return False
        changed, discount = False, 1.0
        if residual is not None and math.isfinite(residual):
            if self.usual is not None and residual > CHANGE_RATIO * self.usual:
                if self._suspect is None:       # new ground or a change: the next block says
                    self._suspect = (float(t[0]), float(residual))
                else:
                    self.change_t, first = self._suspect
                    discount, changed = (self.usual / min(first, residual)) ** 8, True
                    self.changed_by = first / self.usual
                    self.usual = residual   # the new level: the estimate converges from it
                    self._suspect = None
            else:
                self._suspect = None
                keep = 0.0 if self.usual is None else 0.8
                self.usual = keep * (self.usual or 0.0) + (1.0 - keep) * residual
        k = len(self.memory)
        path = np.r_[self.memory, x]
        des = design(path, self.mesh, self.prior.mode)
        measured = np.isfinite(y)
        block = _normal(des, reversible_columns(path, self.mesh),
                        np.r_[np.zeros(k), np.where(measured, y, 0.0)], k, len(path),
                        rows=None if measured.all() else k + np.flatnonzero(measured))
        decay = discount * (1.0 if self.t is None else math.exp(
            -max(0.0, float(t[-1]) - self.t) / self.forgetting_time))
        old = self.normal
        self.normal = _Normal(decay * old.H + block.H, decay * old.b + block.b,
                              decay * old.s + block.s, decay * old.count + block.count,
                              decay * old.total + block.total)
        self.memory = walk(self.memory, x)
        self.t = float(t[-1])
        self.samples += int(measured.sum())
        self.changes += changed
        return changed

    def anchor(self, model: Model) -> None:
        """Pull the uninformed and the long-ago informed cells toward ``model`` (the running)."""
        self.anchor_model = model

    def _anchor_unknowns(self):
        m = self.anchor_model
        prior = Prior.of(Model(m.weights if m.mesh == self.mesh else
                               density.resample(m.weights, self.mesh), m.reversible,
                               self.mesh, m.mode, m.input_range, m.output_range))
        v0, r0, _ = prior.unknowns()
        return np.r_[v0, r0]

    def candidates(self, penalties: Sequence[float] = PENALTIES,
                   smoothness: Sequence[float] = SMOOTHNESS) -> list[tuple[float, Model]]:
        """
        Return ``(penalty, model)`` of the fit of the samples folded so far, per penalty.

        First one fit per weight of ``smoothness`` (the smallest penalty toward
        the anchor, the deviation from the anchor smooth: :data:`SMOOTHNESS`), then
        one per penalty of ``penalties``.  The models are on the prior's mesh
        (resampled from the estimate's).  Raises :class:`IdentificationError`
        before any sample or for a fit without hysteresis.
        """
        if self.normal.count <= 0.0:
            raise IdentificationError('no samples folded yet')
        anchor = self._anchor_unknowns()
        # the reversible pieces at least REVERSIBLE_FLOOR of the anchor's: theta = lb + t,
        # t >= 0, i.e. the normal equations of y - X lb (module docstring)
        lb = np.zeros(len(anchor))
        lb[self.cells:] = REVERSIBLE_FLOOR * anchor[self.cells:]
        eq = self.normal
        shifted = _Normal(eq.H, eq.b - eq.H @ lb, eq.s, eq.count, eq.total - float(eq.s @ lb))
        out = []
        tried = [(min(penalties), weight) for weight in smoothness] + \
            [(rel, 0.0) for rel in penalties]
        problems: dict[float, Problem] = {}
        for rel, weight in tried:
            if weight not in problems:
                problems[weight] = self._problem(shifted, anchor - lb, weight)
            rev = max(rel, REVERSIBLE_PENALTY)
            v, r, offset = problems[weight].solve((0,), rel, rev)
            out.append((rel, self._model(v, r + lb[self.cells:], offset)))
        rel = tried[0][0]
        self.free = problems[tried[0][1]].free_sets[(0,), rel, max(rel, REVERSIBLE_PENALTY)]
        return out

    def _problem(self, eq, anchor, weight):
        """Return the problem of normal equations ``eq``: toward ``anchor``, ``weight`` smooth."""
        c = self.cells
        H, b = eq.H.copy(), eq.b.copy()
        if weight > 0.0:                # mu |L (v - v_anchor)|^2 on the cells
            at, values, norm = _smoothness(self.mesh)
            mu = weight * float(np.trace(H[:c, :c])) / norm
            H.ravel()[at] += mu * values
            L = smoothness(self.mesh)
            b[:c] += mu * (L.T @ (L @ anchor[:c]))
        if self.mesh > 1:               # the same on the reversible part's pieces, always
            Lr = reversible_smoothness(self.mesh)
            LrtLr = Lr.T @ Lr
            mu = REVERSIBLE_SMOOTHNESS * max(float(np.trace(H[c:, c:])), 1e-300) / \
                float(np.trace(LrtLr))
            H[c:, c:] += mu * LrtLr
            b[c:] += mu * (LrtLr @ anchor[c:])
        eq = _Normal(H, b, eq.s, eq.count, eq.total)
        # given normal equations: the problem needs of a design only its mesh, no samples
        problem = Problem(cast(Design, _Mesh(self.mesh)), np.zeros((0, self.mesh)),
                          np.zeros(0), [(0, 0)], None, anchor=anchor, initial=self.free)
        problem.blocks[(0,)] = eq
        return problem

    def _model(self, v, r, offset):
        hyst, rev = float(v.sum()), float(r.sum())
        if not hyst > 0.0:
            raise IdentificationError('the fit found no hysteresis')
        total = hyst + rev
        w = embed(v / hyst, self.mesh)
        if self.mesh != self.prior.mesh:
            w = density.resample(w, self.prior.mesh)
        return Model(w, r / total if rev > 0.0 else None, self.prior.mesh, self.prior.mode,
                     self.prior.input_range, (float(offset), float(offset + total)))


def predict(model: Model, prefix: Sequence[float], u: ArrayLike,
            initial: str = 'negative') -> Floats:
    """Return the outputs of ``model`` on ``u`` from the normalized memory ``prefix``."""
    lo, hi = model.input_range
    lead = lo + (np.asarray(prefix, float) + 1.0) * (0.5 * (hi - lo))
    m = model.preisach_model('negative')
    return np.asarray(m.run(np.r_[lead, np.asarray(u, float)])[len(lead):], dtype=np.float64)


def secant_slopes(u: ArrayLike, y: ArrayLike, span: float
                  ) -> tuple[NDArray[np.int64], Floats]:
    """
    Return ``(index, slope)``: the secant slope from the last reversal, just after each.

    For the samples ``k`` whose input moved at most ``span`` (and more than
    ``span / 10``, so that a measured output's noise does not decide it) since the
    last reversal ``j``: ``(y_k - y_j) / (u_k - u_j)``.
    """
    u, y = np.asarray(u, float), np.asarray(y, float)
    d = np.diff(u)
    moving = np.flatnonzero(d != 0.0)
    if len(moving) < 2:
        return np.zeros(0, np.int64), np.zeros(0)
    sign = np.sign(d[moving])
    turns = moving[1:][sign[1:] != sign[:-1]]      # index of the reversal sample
    last = np.zeros(len(u), np.int64)
    last[turns] = turns
    last = np.maximum.accumulate(last)
    du = u - u[last]
    near = (last > 0) & (np.abs(du) <= span) & (np.abs(du) > span / 10.0)
    k = np.flatnonzero(near)
    return k, (y[k] - y[last[k]]) / du[k]


def rougher(u: ArrayLike, y: ArrayLike, candidate: ArrayLike, running: ArrayLike,
            span: float, ratio: float = ROUGH_RATIO) -> tuple[bool, float]:
    """
    Return whether a candidate's slope after a reversal is near zero where others' is not.

    ``candidate`` and ``running`` are the two models' outputs on the commands
    ``u``, ``y`` the measured outputs.  Rougher: at some sample just after a
    reversal (:func:`secant_slopes`) the candidate's slope is below ``ratio``
    times both the running model's and the measured one -- at more than
    :data:`ROUGH_SHARE` of those samples (one noisy sample decides nothing).
    Also returns that quantile of the ratio of the candidate's slope to the
    lesser of the two (``inf`` without reversals).
    """
    k, cand = secant_slopes(u, candidate, span)
    if not len(k):
        return False, math.inf
    _, run = secant_slopes(u, running, span)
    _, meas = secant_slopes(u, y, span)
    ref = np.minimum(run, meas)
    ok = ref > 0.0
    if not np.any(ok):
        return False, math.inf
    worst = float(np.quantile(cand[ok] / ref[ok], ROUGH_SHARE))
    return worst < ratio, worst
