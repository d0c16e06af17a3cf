"""
Choosing the mesh and the penalties: blocks and folds, scores, the rule (ROS-free).

Every candidate (mesh, smoothness weight, reversible variant) is scored by the
RMS of its non-negative fit on samples that fit did not see (``validation_folds``):

- a long stream (at least :data:`STREAM_SAMPLES` fitted samples, no runs
  given): the held-out end of the record, fitted on the part before it, when
  that end has at least :data:`CV_SAMPLES` samples; else :data:`FOLDS` folds
  of interleaved blocks of the fitted part, each scored by the fit to the others.
  Thousands of samples a score: the lowest wins.
- a sparse record (fewer fitted samples, e.g. quasi-static setpoints) or one
  with runs given (a ``run``/``segment`` column, one file per run): the
  record's own runs, else its cycles (:func:`cycles`: the input's returns to
  its lower extreme), as the folds: leave one out when there are at most
  :data:`MAX_LEAVE_ONE_OUT`, else :data:`FOLDS` interleaved groups of them (too
  few, fewer than :data:`MIN_FOLDS`: the interleaved blocks).  A few hundred
  samples score noisily, so the rule (``choose_simplest``) is the simplest
  candidate whose score is within :data:`STANDARD_ERRORS` standard errors
  (over the folds) of the lowest, simplest meaning, in this order, a smaller
  mesh, a linear reversible part, a larger hysteresis penalty, a larger
  reversible penalty (:func:`simplicity`).  A quarter, not one: a fold's fit
  sees all runs but one, so the larger meshes score worse there than they
  generalize fitted to all of them (docs/identification.md).
"""

from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .problem import Problem

__all__ = ['MESHES', 'LARGE_MESH', 'REVERSIBLE_GRID', 'FOLDS', 'BLOCKS_PER_FOLD',
           'CV_SAMPLES', 'LAMBDA_GRID', 'STREAM_SAMPLES', 'MAX_LEAVE_ONE_OUT', 'MIN_FOLDS',
           'EXTREME_ZONE', 'STANDARD_ERRORS', 'RULE', 'Blocks', 'Folds', 'Candidate', 'rms',
           'cycles', 'validation_folds', 'simplicity', 'choose_simplest', 'search',
           'search_prior']

#: Meshes tried by default (those the data excite), scored on held-out data.
MESHES = (5, 10, 20, 30, 40)
#: Larger meshes search their penalties on half the mesh, then walk from there (``search``).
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
#: Penalty weights tried, relative to trace(H) / trace(L^T L) of the normal equations.
LAMBDA_GRID = (0.0,) + tuple(10.0 ** k for k in range(-6, 1))
#: Fewest fitted samples of a long stream (interleaved blocks or the held-out end score).
STREAM_SAMPLES = 2000
#: Most runs or cycles left out one at a time; more form FOLDS interleaved groups.
MAX_LEAVE_ONE_OUT = 12
#: Fewest runs or cycles that make folds of their own.
MIN_FOLDS = 3
#: Share of the input range at each end that counts as its extreme (:func:`cycles`).
EXTREME_ZONE = 1.0 / 3.0
#: Standard errors of the paired score difference within which the simplest is chosen.
STANDARD_ERRORS = 0.25
#: ``metrics['folds']['rule']`` of the folds of runs or cycles.
RULE = f'simplest within {STANDARD_ERRORS:g} standard error'


#: Sample ranges ``(lo, hi)``; pairs of block index lists ``(fitted, scored)``.
Blocks = list[tuple[int, int]]
Folds = list[tuple[list[int], list[int]]]
#: One entry of ``metrics['search']``: mesh, penalties, score and the folds' scores.
Candidate = dict[str, Any]


def rms(e: ArrayLike) -> float | None:
    """Return the RMS of ``e``, None for no samples."""
    e = np.asarray(e, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if len(e) else None


def cycles(x: ArrayLike, start: int, stop: int) -> list[int]:
    """
    Return the first samples of the cycles of the normalized input ``x[start:stop]``.

    A cycle starts where the input turns at its lower extreme: the lowest
    sample of each visit to the lowest :data:`EXTREME_ZONE` of the range
    (``x <= -1 + 2 EXTREME_ZONE``) that follows a visit to the highest; the
    samples before the first such turn belong to the first cycle.
    """
    x = np.asarray(x, dtype=float)
    low, high = -1.0 + 2.0 * EXTREME_ZONE, 1.0 - 2.0 * EXTREME_ZONE
    firsts: list[int] = [start]
    been_high, turn = False, None
    for k in range(start, stop):
        xk = x[k]
        if xk >= high:
            if turn is not None and turn > start:
                firsts.append(turn)
            been_high, turn = True, None
        elif xk <= low and been_high and (turn is None or xk < x[turn]):
            turn = k
    if turn is not None and turn > firsts[-1]:
        firsts.append(turn)
    return firsts


def _segments(firsts, stop, least):
    """
    Return ``(lo, hi)`` ranges from first samples, merged with a neighbour when short.

    Short: fewer than ``least`` samples or half the median length (the cut end
    of a run, a stray turn).
    """
    edges = sorted(set(f for f in firsts if f < stop)) + [stop]
    spans = list(zip(edges[:-1], edges[1:]))
    least = max(least, int(np.median([hi - lo for lo, hi in spans])) // 2)
    out = []
    for lo, hi in spans:
        if out and (hi - lo < least or out[-1][1] - out[-1][0] < least):
            out[-1] = (out[-1][0], hi)
        else:
            out.append((lo, hi))
    return out


def _interleaved(start, split):
    """Return the interleaved blocks of ``start:split`` and their FOLDS folds."""
    count = FOLDS * BLOCKS_PER_FOLD
    edges = np.linspace(start, split, count + 1).round().astype(int)
    blocks = list(zip(edges[:-1].tolist(), edges[1:].tolist()))
    folds = [([j for j in range(count) if j % FOLDS != i], list(range(i, count, FOLDS)))
             for i in range(FOLDS)]
    return blocks, folds


def validation_folds(x: ArrayLike, start: int, split: int, end: int,
                     runs: Sequence[int] | None = None
                     ) -> tuple[Blocks, Folds, str, dict[str, Any]]:
    """
    Return ``(blocks, folds, how, info)``: sample blocks, (train, score) pairs, why.

    ``blocks`` are ``(lo, hi)`` sample ranges (the held-out end, if any, last);
    ``folds`` pairs of block index lists; ``how`` one line of the scoring,
    ``info`` what ``metrics['folds']`` holds (kind, why, the blocks scored
    alone, the rule).  ``runs`` are the first samples of the given runs.  The
    memory path is known everywhere, so a block continues it.
    """
    fitted = split - start
    tail = [(split, end)] if end > split else []
    if runs is None and fitted >= STREAM_SAMPLES:
        if end - split >= CV_SAMPLES:
            return [(start, split), (split, end)], [([0], [1])], 'holdout', {
                'kind': 'holdout', 'rule': 'lowest',
                'why': f'a long stream ({fitted} fitted samples, at least {STREAM_SAMPLES}) '
                       f'with a held-out end of {end - split} samples (at least '
                       f'{CV_SAMPLES}): the end scores, fitted on the part before it',
                'blocks': [[split, end]]}
        blocks, folds = _interleaved(start, split)
        return blocks + tail, folds, \
            f'{FOLDS}-fold, {len(blocks)} interleaved blocks of the fitted part', {
                'kind': 'interleaved', 'rule': 'lowest',
                'why': f'a long stream ({fitted} fitted samples, at least {STREAM_SAMPLES}) '
                       f'with a held-out end of {end - split} samples (fewer than '
                       f'{CV_SAMPLES})', 'blocks': [list(b) for b in blocks]}
    least = 2
    if runs is not None:
        kind = 'runs'
        segments = _segments([max(start, r) for r in runs if r < split], split, least)
        why = f'{len(segments)} runs in the fitted part (as given)'
    if runs is None or len(segments) < MIN_FOLDS:
        kind = 'cycles'
        segments = _segments(cycles(x, start, split), split, least)
        why = (f'a sparse record ({fitted} fitted samples, fewer than {STREAM_SAMPLES})'
               if runs is None else f'{why}, too few (fewer than {MIN_FOLDS})') + \
            f': {len(segments)} cycles of the input (its returns to the lower extreme)'
    if len(segments) < MIN_FOLDS:
        blocks, folds = _interleaved(start, split)
        return blocks + tail, folds, \
            f'{FOLDS}-fold, {len(blocks)} interleaved blocks of the fitted part', {
                'kind': 'interleaved', 'rule': RULE,
                'standard_errors': STANDARD_ERRORS,
                'why': f'{why}, too few (fewer than {MIN_FOLDS})',
                'blocks': [list(b) for b in blocks]}
    count = len(segments)
    if count <= MAX_LEAVE_ONE_OUT:
        folds = [([j for j in range(count) if j != i], [i]) for i in range(count)]
        how = f'leave one of {count} {kind} out'
    else:
        folds = [([j for j in range(count) if j % FOLDS != i], list(range(i, count, FOLDS)))
                 for i in range(FOLDS)]
        how = f'{FOLDS}-fold, {count} {kind} in interleaved groups'
    return segments + tail, folds, how, {
        'kind': kind, 'rule': RULE, 'standard_errors': STANDARD_ERRORS, 'why': f'{why}: {how}',
        'blocks': [list(b) for b in segments]}


def simplicity(candidate: Candidate) -> tuple[int, bool, float, float]:
    """
    Return the sort key of a candidate of ``metrics['search']``, simplest first.

    A smaller mesh, then a linear reversible part, then a larger hysteresis
    penalty, then a larger reversible penalty.
    """
    rev = candidate['reversible']
    return (candidate['mesh'], rev != 'linear', -candidate['regularization_relative'],
            0.0 if rev == 'linear' else -rev)


def choose_simplest(candidates: Sequence[Candidate],
                    errors: float = STANDARD_ERRORS) -> Candidate:
    """
    Return the simplest of ``candidates`` within ``errors`` standard errors of the lowest.

    A candidate is within them when its score exceeds the lowest by at most
    ``errors`` times the standard error of the difference (its fold RMS values
    less the lowest's, fold by fold: their standard deviation over the square
    root of their count).  Paired by fold, the differences leave out what the folds share
    (a run harder than the others for every candidate).
    """
    best = min(candidates, key=lambda c: c['validation_rms'])
    ref = np.asarray(best['fold_rms'])

    def within(c):
        d = np.asarray(c['fold_rms']) - ref
        return c['validation_rms'] <= best['validation_rms'] + \
            errors * float(np.std(d, ddof=1)) / np.sqrt(len(d))
    return min((c for c in candidates if c is best or within(c)), key=simplicity)


def _score(problem, blocks, folds, rel, rev):
    """
    Return ``(rms, per_fold)``: the RMS over the scoring blocks of the fits to the others.

    ``per_fold`` are the folds' own RMS values.
    """
    err, per_fold = [], []
    for train, test in folds:
        params = problem.solve(train, rel, rev)
        e = np.concatenate([problem.y[lo:hi] - problem.predict(params, lo, hi)
                            for lo, hi in (blocks[i] for i in test)])
        err.append(e)
        per_fold.append(rms(e))
    return rms(np.concatenate(err)), per_fold


class _Tried:
    """The candidates of one search: each scored once, listed in ``tried``, the best kept."""

    def __init__(self, problem, blocks, folds, tried, label=None, tied=False):
        self.problem, self.blocks, self.folds, self.tried = problem, blocks, folds, tried
        self.label, self.tied, self.best = label, tied, None

    def __call__(self, rel, rev):
        """Score ``(rel, rev)`` (``(rel, rel)`` if tied); return whether it is the best yet."""
        if self.tied:
            rev = rel
        score, per_fold = _score(self.problem, self.blocks, self.folds, rel, rev)
        self.tried.append({'mesh': self.problem.des.n, 'regularization_relative': rel,
                           'reversible': self.label or ('linear' if rev is None else rev),
                           'validation_rms': score, 'fold_rms': per_fold})
        better = self.best is None or score < self.best[0]
        if better:
            self.best = (score, rel, rev)
        return better

    def descend(self, grid, rev):
        """Try ``grid`` largest first until the score has risen twice in a row."""
        rises = 0
        for rel in sorted(grid, reverse=True):
            rises = 0 if self(rel, rev) else rises + 1
            if rises == 2:
                break

    def walk(self, grid, here, rev):
        """Try ``grid[here]``, then each direction on while the score falls."""
        self(grid[here], rev)
        for step in (-1, 1):
            k = here + step
            while 0 <= k < len(grid) and self(grid[k], rev):
                k += step


def _determined(problem, blocks, folds):
    """
    Return the penalties of :data:`LAMBDA_GRID` whose fits the data determine.

    Without a penalty a mesh whose unknowns (cells and pieces of ``R``)
    outnumber the samples of a fold's fit is not determined by them: its
    solution, and so its score, depends on the solver's path (its warm start),
    not on the data.  Then the penalty 0 is not tried.
    """
    least = min(sum(blocks[i][1] - blocks[i][0] for i in train) for train, _ in folds)
    if least > problem.cells + problem.pieces:
        return LAMBDA_GRID
    return tuple(rel for rel in LAMBDA_GRID if rel > 0.0)


def search(problem: Problem, blocks: Blocks, folds: Folds, tried: list[Candidate],
           near: tuple[float, float | None] | None = None) -> tuple[float, float, float | None]:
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
    attempt = _Tried(problem, blocks, folds, tried)
    grid = _determined(problem, blocks, folds)
    if near is not None:
        grid = sorted(grid, reverse=True)
        attempt.walk(grid, int(np.argmin(np.abs(np.array(grid) - near[0]))), near[1])
        for rev in REVERSIBLE_GRID:
            if rev != near[1]:
                attempt(attempt.best[1], rev)
        return attempt.best
    attempt.descend(grid, None)
    for rev in REVERSIBLE_GRID[1:]:
        attempt(attempt.best[1], rev)
    if attempt.best[2] is not None:     # the hysteresis penalty's neighbours with that variant
        rel, rev = attempt.best[1], attempt.best[2]
        for near in (float(f'{rel * 10.0:.12g}'), float(f'{rel * 0.1:.12g}')):
            if 0.0 < near <= max(LAMBDA_GRID):
                attempt(near, rev)
    return attempt.best


def search_prior(problem: Problem, blocks: Blocks, folds: Folds, tried: list[Candidate],
                 grid: Sequence[float], near: float | None = None) -> tuple[float, float, float]:
    """
    Return ``(score, rel, rel)`` of the best weight of the penalty toward a prior.

    Over ``grid`` largest first until the score has risen twice in a row; given
    ``near`` (the weight of the previous fit, e.g. the running model's), a walk
    from the grid's weight nearest to it (in decades) to both neighbours and on
    while the score falls: two or three solves when nothing changed.  The cells
    and the pieces of ``R`` take the same relative weight.
    """
    attempt = _Tried(problem, blocks, folds, tried, label='toward the prior', tied=True)
    if near is None:
        attempt.descend(grid, None)
    else:
        grid = sorted(grid, reverse=True)
        decades = np.abs(np.log10(grid) - np.log10(max(near, 1e-300)))
        attempt.walk(grid, int(np.argmin(decades)), None)
    return attempt.best
