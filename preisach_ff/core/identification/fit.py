"""
The entry point of the identification: :func:`identify` and its result :class:`Fit`.

:func:`identify` checks the samples (``_check``), chooses the mesh and the
penalties (``_choose``, over :mod:`.selection`) and fits and reports the
chosen candidate (``_report``); see :mod:`preisach_ff.core.identification`
for the model and the method (ROS-free).
"""

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..options import MODES
from .rows import (IdentificationError, _embed, design, memory_start, reversible_columns,
                   unexcited_fraction)
from .problem import _Problem
from .selection import (BLOCKS_PER_FOLD, FOLDS, LARGE_MESH, MESHES, _choose_simplest, _folds,
                        _rms, _search)

__all__ = ['Fit', 'identify', 'MIN_SAMPLES', 'MAX_UNEXCITED', 'MEMORY']

#: How the memory passes from one run to the next (``identify(memory=...)``).
MEMORY = ('carried', 'wiped')

#: Fewest samples a fit takes (training part, after the left-out start).
MIN_SAMPLES = 20
#: Largest share of the plane the data may leave unswitched before the fit is refused.
MAX_UNEXCITED = 0.5

Floats = NDArray[np.float64]


@dataclass
class Fit:
    """
    An identified Preisach model and how well it fits.

    ``weights`` follow :mod:`preisach_ff.core.density` (``n x n``, lower
    triangle, sum one); ``reversible`` the pieces of the reversible part
    (:func:`~preisach_ff.core.preisach.check_reversible`, None for none);
    ``regularization`` the absolute smoothness weight; ``prediction`` is the
    model output for the samples from ``start`` on (``split`` ends the training
    part); ``metrics`` what ``metrics.json`` holds (``_report``), ``notes``
    one line each of what the fit decided or warns of.
    """

    weights: Floats
    reversible: Floats | None
    mesh: int
    mode: str
    input_range: tuple[float, float]
    output_range: tuple[float, float]
    regularization: float
    start: int
    split: int
    prediction: Floats
    metrics: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass
class _Data:
    """The checked samples of a fit: normalized input, parts, ranges, candidate meshes."""

    u: Floats
    y: Floats
    x: Floats
    start: int
    split: int
    input_range: tuple[float, float]
    fixed: tuple[float, float] | None
    meshes: tuple[int, ...]
    unexcited: dict[int, float]
    notes: list[str]
    runs: list[int] | None = None
    wipes: list[int] = field(default_factory=list)


@dataclass
class _Choice:
    """The chosen candidate: mesh, penalties, its problem, and how it was chosen."""

    mesh: int
    rel: float
    rev: float | None
    problem: _Problem
    blocks: list[tuple[int, int]]
    how: str
    tried: list[dict[str, Any]]
    folds: dict[str, Any]


def _range(values, given, what):
    if given is not None:
        lo, hi = (float(v) for v in given)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise IdentificationError(f'{what} must be two finite numbers with min < max, '
                                      f'got {given!r}')
        return (lo, hi), f'{what} [{lo:g}, {hi:g}] as given'
    lo, hi = float(np.min(values)), float(np.max(values))
    return (lo, hi), None


def _max(e):
    return float(np.max(np.abs(e))) if len(e) else None


def _baseline(u, y, start, split):
    """Return the errors of the straight line fitted to ``start:split``, on ``start:``."""
    line = np.polyfit(u[start:split], y[start:split], 1)
    return y[start:] - np.polyval(line, u[start:])


def identify(u: ArrayLike, y: ArrayLike, mesh: int | None = None, mode: str = 'continuous',
             holdout: float = 0.2, input_range: Sequence[float] | None = None,
             output_range: Sequence[float] | None = None, leave_out_start: bool = True,
             progress: Callable[..., Iterable[Any]] | None = None,
             runs: ArrayLike | None = None, memory: str = 'carried') -> Fit:
    """
    Fit a Preisach model with a reversible part, ``y = H[u] + R(u)``, to samples in order.

    The mesh, the smoothness weight and the reversible variant (linear, or
    piecewise on the mesh with its own smoothness weight) are chosen by the RMS
    of non-negative fits on samples they were not fitted to
    (:mod:`.selection`): on a long stream (at least :data:`STREAM_SAMPLES`
    fitted samples) the lowest on the held-out end (fit: the part before it)
    when it has at least :data:`CV_SAMPLES` samples, else on :data:`FOLDS` folds
    of interleaved blocks of the fitted part (fit: the other blocks; so also
    with ``holdout=0``); on a sparse record, or with ``runs``, the simplest
    within one standard error of the lowest, leaving out one run (or cycle of
    the input) at a time.  The model returned is then fitted to the whole
    fitted part.  With the held-out end scoring, ``metrics['validation_rms']``
    is the chosen candidate's own score (the end chose it: an optimistic
    error); with folds the held-out end, if any, took no part in the choice.
    ``metrics['search']`` lists every candidate, ``metrics['selection']`` says
    which scoring chose, ``metrics['folds']`` which folds and why.  The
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
        first (``_search``).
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
    runs : array_like, optional
        A label per sample: each change of label starts a run (a ``run`` or
        ``segment`` column, one file per run).  The runs are the folds of the
        validation; default the input's cycles on a sparse record.
    memory : {'carried', 'wiped'}
        ``carried``: the runs are one history, the memory passes on;
        ``wiped``: each run is an experiment of its own that starts from
        saturation (the one nearer its first input): the memory is wiped before
        its first sample and nothing is left out at the start.

    Raises
    ------
    IdentificationError
        Too few samples, an input that never reverses, an input range that
        leaves more than :data:`MAX_UNEXCITED` of the plane unswitched, a
        singular fit.

    """
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api='blas'):
        started = time.perf_counter()
        data = _check(u, y, mesh, mode, holdout, input_range, output_range, leave_out_start,
                      runs, memory)
        return _report(data, _choose(data, mode, progress), mode, started)


def _check(u: ArrayLike, y: ArrayLike, mesh: int | None, mode: str, holdout: float,
           input_range: Sequence[float] | None, output_range: Sequence[float] | None,
           leave_out_start: bool, runs: ArrayLike | None = None,
           memory: str = 'carried') -> _Data:
    """Return the checked samples of :func:`identify`; raise on what cannot be fitted."""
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
    if memory not in MEMORY:
        raise IdentificationError(f'memory must be one of {MEMORY}, got {memory!r}')
    firsts = None
    if runs is not None:
        labels = np.asarray(runs).ravel()
        if len(labels) != len(u):
            raise IdentificationError(f'{len(labels)} run labels but {len(u)} samples')
        firsts = [0] + (np.flatnonzero(labels[1:] != labels[:-1]) + 1).tolist()
    wipes = (firsts or [0]) if memory == 'wiped' else []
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
    if memory == 'wiped':
        notes.append(f'memory wiped at the start of each of the {len(firsts or [0])} runs '
                     '(each starts from saturation): nothing left out at the start')
    elif leave_out_start:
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
    unexcited = {m: unexcited_fraction(x[start:split], m) for m in meshes}
    usable = tuple(m for m in meshes if unexcited[m] <= MAX_UNEXCITED)
    if not usable:
        m = meshes[0]
        raise IdentificationError(
            f'unexcited_fraction {unexcited[m]:.2f}: the input [{u[start:split].min():g}, '
            f'{u[start:split].max():g}] never switches most of the plane of input range '
            f'[{u_lo:g}, {u_hi:g}] (at most {MAX_UNEXCITED:g}); narrow --input-range')
    return _Data(u, y, x, start, split, (u_lo, u_hi), fixed, usable, unexcited, notes,
                 firsts, wipes)


def _choose(data: _Data, mode: str, progress: Callable[..., Iterable[Any]] | None) -> _Choice:
    """Return the chosen candidate over the meshes and penalties (:mod:`.selection`)."""
    blocks, folds, how, info = _folds(data.x, data.start, data.split, len(data.u), data.runs)
    tried: list[dict[str, Any]] = []
    best: tuple[float, int, float, float | None, _Problem] | None = None
    previous = None
    meshes = data.meshes

    def problem_of(m):
        return _Problem(design(data.x, m, mode, data.wipes), reversible_columns(data.x, m),
                        data.y, blocks, data.fixed)

    for m in (meshes if progress is None else progress(meshes, len(meshes))):
        problem = problem_of(m)
        near = None
        if m > LARGE_MESH:
            previous = problem_of(m // 2)
            near = _search(previous, blocks, folds, tried)[1:]
            data.notes.append(f'mesh {m}: the penalties searched on mesh {m // 2}, then their '
                              f'neighbours on mesh {m} (metrics search)')
        if previous is not None:     # and let go of its normal equations
            problem.refine(previous)
            previous = None
        score, rel, rev = _search(problem, blocks, folds, tried, near)
        if best is None or score < best[0]:
            best = (score, m, rel, rev, problem)
        previous = problem
    assert best is not None     # meshes is not empty (_check)
    _, mesh, rel, rev, problem = best
    rule = 'the lowest RMS'
    if info['rule'] != 'lowest':
        chosen = _choose_simplest([c for c in tried if c['mesh'] in meshes])
        rule = 'the simplest within one standard error of the lowest RMS'
        if chosen['mesh'] != mesh:
            problem = problem_of(chosen['mesh'])
        mesh, rel = chosen['mesh'], chosen['regularization_relative']
        rev = None if chosen['reversible'] == 'linear' else chosen['reversible']
    if len(meshes) > 1:
        data.notes.append(f'mesh {mesh} of {", ".join(map(str, meshes))}: {rule} on '
                          f'{how} (metrics search, folds)')
    return _Choice(mesh, rel, rev, problem, blocks, how, tried, info)


def _report(data: _Data, choice: _Choice, mode: str, started: float) -> Fit:
    """Fit the chosen candidate to the whole fitted part; return it with its metrics."""
    u, y, start, split, notes = data.u, data.y, data.start, data.split, data.notes
    mesh, rel, rev, problem = choice.mesh, choice.rel, choice.rev, choice.problem
    fit_count = split - start
    unexcited = data.unexcited[mesh]
    if unexcited > 0.05:
        notes.append(f'warning: unexcited_fraction {unexcited:.2f}: those cells keep the '
                     'smoothness prior')
    train = [i for i, (lo, hi) in enumerate(choice.blocks) if hi <= split]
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
    u_lo, u_hi = data.input_range
    out_range = data.fixed or (float(offset), float(offset + total))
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
        'selection': choice.how, 'search': choice.tried, 'folds': choice.folds,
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
