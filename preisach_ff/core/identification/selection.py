"""
Choosing the mesh and the penalties: blocks and folds, scores, the search (ROS-free).

Every candidate (mesh, smoothness weight, reversible variant) is scored by the
RMS of its non-negative fit on samples that fit did not see: the held-out end
of the record, fitted on the part before it, when that end has at least
:data:`CV_SAMPLES` samples; else :data:`FOLDS` folds of interleaved blocks of
the fitted part, each scored by the fit to the other blocks (``_blocks``).
"""

import numpy as np

__all__ = ['MESHES', 'LARGE_MESH', 'REVERSIBLE_GRID', 'FOLDS', 'BLOCKS_PER_FOLD',
           'CV_SAMPLES', 'LAMBDA_GRID']

#: Meshes tried by default (those the data excite), scored on held-out data.
MESHES = (5, 10, 20, 30, 40)
#: Larger meshes search their penalties on half the mesh, then walk from there (``_search``).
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


def _rms(e):
    """Return the RMS of ``e``, None for no samples."""
    return float(np.sqrt(np.mean(e * e))) if len(e) else None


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


class _Tried:
    """The candidates of one search: each scored once, listed in ``tried``, the best kept."""

    def __init__(self, problem, blocks, folds, tried, label=None, tied=False):
        self.problem, self.blocks, self.folds, self.tried = problem, blocks, folds, tried
        self.label, self.tied, self.best = label, tied, None

    def __call__(self, rel, rev):
        """Score ``(rel, rev)`` (``(rel, rel)`` if tied); return whether it is the best yet."""
        if self.tied:
            rev = rel
        score = _score(self.problem, self.blocks, self.folds, rel, rev)
        self.tried.append({'mesh': self.problem.des.n, 'regularization_relative': rel,
                           'reversible': self.label or ('linear' if rev is None else rev),
                           'validation_rms': score})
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
    attempt = _Tried(problem, blocks, folds, tried)
    if near is not None:
        grid = sorted(LAMBDA_GRID, reverse=True)
        attempt.walk(grid, int(np.argmin(np.abs(np.array(grid) - near[0]))), near[1])
        for rev in REVERSIBLE_GRID:
            if rev != near[1]:
                attempt(attempt.best[1], rev)
        return attempt.best
    attempt.descend(LAMBDA_GRID, None)
    for rev in REVERSIBLE_GRID[1:]:
        attempt(attempt.best[1], rev)
    if attempt.best[2] is not None:     # the hysteresis penalty's neighbours with that variant
        rel, rev = attempt.best[1], attempt.best[2]
        for near in (rel * 10.0, rel * 0.1):
            if 0.0 < near <= max(LAMBDA_GRID):
                attempt(near, rev)
    return attempt.best


def _search_prior(problem, blocks, folds, tried, grid, near=None):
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
