"""
The entry point of the identification: :func:`identify` and its result :class:`Fit`.

:func:`identify` checks the samples (``_check``), chooses the mesh and the
penalties (``_choose``, over :mod:`.selection`) and fits and reports the
chosen candidate (``_report``), with a prior also against the prior
(``_judge``); see :mod:`preisach_ff.core.identification`
for the model and the method (ROS-free).
"""

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..options import MODES
from .rows import (IdentificationError, embed, design, memory_start, reversible_columns,
                   unexcited_fraction)
from .model import Model
from .prior import PRIOR_GRID, Prior
from .problem import Problem
from .selection import (BLOCKS_PER_FOLD, FOLDS, LARGE_MESH, MESHES, RULE,
                        choose_simplest, validation_folds, rms, search, search_prior)

__all__ = ['Fit', 'identify', 'MIN_SAMPLES', 'MAX_UNEXCITED', 'BETWEEN_RUNS']

#: How the memory passes from one run to the next (``identify(between_runs=...)``).
BETWEEN_RUNS = ('carried', 'wiped')

#: Fewest samples a fit takes (training part, after the left-out start).
MIN_SAMPLES = 20
#: Largest share of the plane the data may leave unswitched before the fit is refused.
MAX_UNEXCITED = 0.5

Floats = NDArray[np.float64]


@dataclass
class Fit(Model):
    """
    An identified Preisach model (:class:`~.model.Model`) and how well it fits.

    ``regularization`` the absolute weight of the penalty (smoothness, or
    toward the prior); ``prediction`` is the model output for the samples from
    ``start`` on (``split`` ends the training part); ``metrics`` what
    ``metrics.json`` holds (:func:`identify`), ``notes`` one line each of what
    the fit decided or warns of; ``free_set`` the unknowns the last solve left
    free (for ``identify(..., warm_start=fit)``; also when the prior was kept).
    """

    regularization: float
    start: int
    split: int
    prediction: Floats
    metrics: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    free_set: NDArray[np.bool_] | None = None


@dataclass
class _Data:
    """The checked samples of a fit: normalized input, parts, ranges, candidate meshes."""

    u: Floats
    y: Floats
    x: Floats
    mode: str
    start: int
    split: int
    input_range: tuple[float, float]
    fixed: tuple[float, float] | None
    meshes: tuple[int, ...]
    unexcited: dict[int, float]
    notes: list[str]
    prior: Prior | None
    lead: int = 0       # the samples of a given memory, before the first one
    runs: list[int] | None = None       # the first samples of the runs given
    wipes: list[int] = field(default_factory=list)  # memory wiped before these samples
    held_out: dict[str, Any] = field(default_factory=dict)  # metrics['holdout']


@dataclass
class _Choice:
    """The chosen candidate: mesh, penalties, its problem, and how it was chosen."""

    mesh: int
    rel: float
    rev: float | None
    problem: Problem
    blocks: list[tuple[int, int]]
    folds: list[tuple[list[int], list[int]]]
    how: str
    tried: list[dict[str, Any]]
    folds_info: dict[str, Any] = field(default_factory=dict)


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


def identify(u: ArrayLike, y: ArrayLike, mesh: int | None = None, mode: str | None = None,
             holdout: float = 0.2, input_range: Sequence[float] | None = None,
             output_range: Sequence[float] | None = None, leave_out_start: bool = True,
             progress: Callable[..., Iterable[Any]] | None = None,
             prior: Prior | None = None, warm_start: Fit | None = None,
             memory: Sequence[float] | None = None, runs: ArrayLike | None = None,
             between_runs: str = 'carried') -> Fit:
    """
    Fit a Preisach model with a reversible part, ``y = H[u] + R(u)``, to samples in order.

    The mesh, the smoothness weight and the reversible variant (linear, or
    piecewise on the mesh with its own smoothness weight) are chosen by the RMS
    of non-negative fits on samples they were not fitted to
    (:mod:`.selection`): on a long stream (at least
    :data:`~.selection.STREAM_SAMPLES` fitted samples) the lowest on the
    held-out end (fit: the part before it) when it has at least
    :data:`CV_SAMPLES` samples, else on :data:`FOLDS` folds of interleaved
    blocks of the fitted part (fit: the other blocks; so also with
    ``holdout=0``); on a sparse record, or with ``runs``, the simplest within
    :data:`~.selection.STANDARD_ERRORS` standard errors of the lowest, leaving
    out one run (or cycle of the input) at a time.  The model returned is
    then fitted to the whole fitted part.  With the held-out end scoring,
    ``metrics['validation_rms']`` is the chosen candidate's own score (the
    end chose it: an optimistic error); with
    folds the held-out end, if any, took no part in the choice.
    ``metrics['search']`` lists every candidate, ``metrics['selection']`` says
    which scoring chose, ``metrics['folds']`` which folds and why.
    ``metrics['informed_share']`` is the share of the plane's area (``alpha >=
    beta`` of the input range; a diagonal cell counts half) whose cell-centre
    relays the fitted samples toggled (``1 - unexcited_fraction``).

    With a ``prior`` (:class:`~.prior.Prior`: e.g. the running model, and a
    recording of an ordinary compensated run) the mesh, mode and input range
    are the prior's, the weights are penalized toward the prior's instead of
    toward smoothness (the weight of that penalty chosen as above, over
    :data:`~.prior.PRIOR_GRID`), and a run that leaves most of the plane
    unswitched is fitted all the same: those cells keep the prior's weights.
    The fit never returns a model that predicts worse than the prior on the
    samples it is judged on (the held-out end; without one, the k-fold
    scoring blocks): then ``metrics['kept_prior']`` is true, a note says so
    and the prior's model is returned; ``metrics['prior_validation_rms']`` and
    ``metrics['candidate_validation_rms']`` are the two RMS compared.  The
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
        first (``search``).
    mode : {'continuous', 'discrete'}, optional
        Model to fit (see :mod:`preisach_ff.core.preisach`); default
        ``continuous``, or the prior's.
    holdout : float
        Fraction of the samples at the end kept for validation (``0 <= F < 1``);
        the validation continues the memory of the training part.
    input_range, output_range : (float, float), optional
        Fixed ranges; default the input's extremes and the fitted saturation
        outputs.
    leave_out_start : bool
        Leave out the samples before the input first reaches both its extremes
        (the unknown initial memory is wiped there); not with a ``memory``.
    memory : sequence of float, optional
        The memory before the first sample, as inputs whose walk from negative
        saturation leaves it (e.g. the inputs of the running model's
        ``PreisachModel.reversals``, oldest first, then its ``input``); default
        unknown (negative saturation, and ``leave_out_start``).  A window of a
        running loop needs it: the relays that the window never switches but
        its history left up are then the model's, not the offset's.
    progress : callable, optional
        ``progress(iterable, total)`` wraps the loop over the candidate meshes.
    runs : array_like, optional
        A label per sample: each change of label starts a run (a ``run`` or
        ``segment`` column, one file per run).  The runs are the folds of the
        validation (:mod:`.selection`); default the input's cycles on a sparse
        record (fewer than :data:`~.selection.STREAM_SAMPLES` fitted samples).
    between_runs : {'carried', 'wiped'}
        ``carried``: the runs are one history, the memory passes on;
        ``wiped``: each run is an experiment of its own that starts from
        saturation (the one nearer its first input): the memory is wiped before
        its first sample and nothing is left out at the start.
    prior : Prior, optional
        The model to keep where the data say nothing (above).
    warm_start : Fit, optional
        A previous fit with this prior's mesh (e.g. of the previous window of
        an online identifier): the solves start from its free set and the
        search walks from its penalty weight (two or three solves when little
        changed).

    Raises
    ------
    IdentificationError
        Too few samples, an input that never reverses, an input range that
        leaves more than :data:`MAX_UNEXCITED` of the plane unswitched (without
        a prior), a singular fit, a ``mesh``, ``mode`` or ``input_range`` other
        than the prior's.

    """
    from scipy import linalg, sparse  # noqa: F401  (loaded before the limit, so it holds)
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api='blas'):
        started = time.perf_counter()
        data = _check(u, y, mesh, mode, holdout, input_range, output_range, leave_out_start,
                      prior, memory, runs, between_runs)
        choice = _choose(data, progress, warm_start)
        fit = _report(data, choice)
        if prior is not None:
            fit = _judge(data, prior, fit, choice.problem)
        fit.metrics['wall_time_s'] = time.perf_counter() - started
        return fit


def _with_prior(prior, mesh, mode, input_range):
    """Return the mesh, mode and input range of a fit toward ``prior`` (its own)."""
    if mesh is not None and mesh != prior.mesh:
        raise IdentificationError(f'mesh {mesh} is not the prior\'s mesh {prior.mesh}')
    if mode is not None and mode != prior.mode:
        raise IdentificationError(f'mode {mode!r} is not the prior\'s mode {prior.mode!r}')
    if input_range is not None and tuple(float(v) for v in input_range) != prior.input_range:
        raise IdentificationError(f'input range {list(input_range)} is not the prior\'s '
                                  f'{list(prior.input_range)}')
    return prior.mesh, prior.mode, prior.input_range


def _check(u: ArrayLike, y: ArrayLike, mesh: int | None, mode: str | None, holdout: float,
           input_range: Sequence[float] | None, output_range: Sequence[float] | None,
           leave_out_start: bool, prior: Prior | None,
           memory: Sequence[float] | None = None, runs: ArrayLike | None = None,
           between_runs: str = 'carried') -> _Data:
    """Return the checked samples of :func:`identify`; raise on what cannot be fitted."""
    u, y = np.asarray(u, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    notes = []
    if prior is not None:
        mesh, mode, input_range = _with_prior(prior, mesh, mode, input_range)
        notes.append(f'toward the prior: mesh {mesh} {mode}, input range '
                     f'[{input_range[0]:g}, {input_range[1]:g}] of the prior')
    mode = 'continuous' if mode is None else mode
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
    if between_runs not in BETWEEN_RUNS:
        raise IdentificationError(f'between_runs must be one of {BETWEEN_RUNS}, got '
                                  f'{between_runs!r}')
    firsts = None
    if runs is not None:
        labels = np.asarray(runs).ravel()
        if len(labels) != len(u):
            raise IdentificationError(f'{len(labels)} run labels but {len(u)} samples')
        firsts = [0] + (np.flatnonzero(labels[1:] != labels[:-1]) + 1).tolist()
    wipes = (firsts or [0]) if between_runs == 'wiped' else []
    d = np.diff(u)
    d = d[d != 0.0]
    if len(d) == 0 or np.all(d > 0) or np.all(d < 0):
        raise IdentificationError(f'the input never reverses (it runs from {u[0]:g} to '
                                  f'{u[-1]:g}): the hysteresis is not excited')
    (u_lo, u_hi), why = _range(u, input_range, 'input range')
    if prior is None:
        notes.append(why or f'input range [{u_lo:g}, {u_hi:g}]: the extremes of the input '
                     '(the model saturates there)')
    x = np.clip((2.0 * u - (u_lo + u_hi)) / (u_hi - u_lo), -1.0, 1.0)
    start = 0
    if between_runs == 'wiped':
        notes.append(f'memory wiped at the start of each of the {len(firsts or [0])} runs '
                     '(each starts from saturation): nothing left out at the start')
    elif leave_out_start and memory is None:
        start = memory_start(u)
        notes.append(f'left out the first {start} samples: before the input first reaches '
                     'both its extremes the initial memory is unknown (it is wiped there)')
    split = start + int(round((len(u) - start) * (1.0 - holdout)))
    split, held_out = _snap(split, start, len(u), holdout, firsts, notes)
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
    usable = tuple(m for m in meshes if prior is not None or unexcited[m] <= MAX_UNEXCITED)
    if not usable:
        m = meshes[0]
        raise IdentificationError(
            f'unexcited_fraction {unexcited[m]:.2f}: the input [{u[start:split].min():g}, '
            f'{u[start:split].max():g}] never switches most of the plane of input range '
            f'[{u_lo:g}, {u_hi:g}] (at most {MAX_UNEXCITED:g}); narrow --input-range, or '
            'give a prior model (--prior) to keep the rest from')
    lead = 0
    if memory is not None:      # walked first, fitted never
        path = np.asarray(memory, dtype=float).ravel()
        if not np.all(np.isfinite(path)):
            raise IdentificationError('memory must be finite inputs')
        lead = len(path)
        u, y = np.r_[path, u], np.r_[np.zeros(lead), y]
        x = np.r_[np.clip((2.0 * path - (u_lo + u_hi)) / (u_hi - u_lo), -1.0, 1.0), x]
        start, split = start + lead, split + lead
        notes.append(f'the memory before the first sample: the walk of {lead} inputs')
        firsts = None if firsts is None else [f + lead for f in firsts]
        wipes = [f + lead for f in wipes]
    return _Data(u, y, x, mode, start, split, (u_lo, u_hi), fixed, usable, unexcited, notes,
                 prior, lead, firsts, wipes, held_out)


def _snap(split, start, count, holdout, firsts, notes):
    """
    Return ``(split, held_out)``: the held-out end moved to the nearest run start, and why.

    With runs given, a held-out end holds out whole runs: it starts at the
    run start nearest the requested one that leaves at least
    :data:`MIN_SAMPLES` fitted (none such: as requested).  ``held_out`` is
    ``metrics['holdout']``.
    """
    requested = split
    held_out = {'requested': float(holdout), 'requested_split': int(split),
                'split': int(split), 'run_boundary': False, 'why': 'as requested'}
    if firsts is None or holdout == 0.0:
        if firsts is None and holdout > 0.0:
            held_out['why'] = 'as requested (no runs given)'
        return split, held_out
    starts = [f for f in firsts if start + MIN_SAMPLES <= f < count]
    if not starts:
        held_out['why'] = 'as requested: no run start leaves enough samples to fit'
        return split, held_out
    split = min(starts, key=lambda f: (abs(f - requested), f))
    run = firsts.index(split)
    held_out.update(split=int(split), run_boundary=True,
                    why=f'the start of run {run + 1} of {len(firsts)}, the nearest to the '
                        f'requested sample {requested}: whole runs held out')
    if split != requested:
        notes.append(f'held out from sample {split}, the start of run {run + 1} of '
                     f'{len(firsts)} (holdout {holdout:g} asked for sample {requested}): '
                     f'the last {len(firsts) - run} runs held out whole')
    return split, held_out


def _choose(data: _Data, progress: Callable[..., Iterable[Any]] | None,
            warm_start: Fit | None) -> _Choice:
    """Return the chosen candidate over the meshes and penalties (:mod:`.selection`)."""
    blocks, folds, how, info = validation_folds(data.x, data.start, data.split, len(data.u),
                                                data.runs)
    tried: list[dict[str, Any]] = []
    if data.prior is not None:      # the prior's own rule: the lowest score
        choice = _choose_prior(data, blocks, folds, how, tried, warm_start)
        choice.folds_info = dict(info, rule='lowest')
        choice.folds_info.pop('standard_errors', None)
        return choice
    best: tuple[float, int, float, float | None, Problem] | None = None
    previous = None
    meshes = data.meshes

    def problem_of(m):
        return Problem(design(data.x, m, data.mode, data.wipes),
                       reversible_columns(data.x, m), data.y, blocks, data.fixed)

    for m in (meshes if progress is None else progress(meshes, len(meshes))):
        problem = problem_of(m)
        near = None
        if m > LARGE_MESH:
            previous = problem_of(m // 2)
            near = search(previous, blocks, folds, tried)[1:]
            data.notes.append(f'mesh {m}: the penalties searched on mesh {m // 2}, then their '
                              f'neighbours on mesh {m} (metrics search)')
        if previous is not None:     # and let go of its normal equations
            problem.refine(previous)
            previous = None
        score, rel, rev = search(problem, blocks, folds, tried, near)
        if best is None or score < best[0]:
            best = (score, m, rel, rev, problem)
        previous = problem
    assert best is not None     # meshes is not empty (_check)
    _, mesh, rel, rev, problem = best
    rule = 'the lowest RMS'
    if info['rule'] != 'lowest':
        chosen = choose_simplest([c for c in tried if c['mesh'] in meshes])
        rule = f'the {RULE} of the lowest RMS'
        if chosen['mesh'] != mesh:
            problem = problem_of(chosen['mesh'])
        mesh, rel = chosen['mesh'], chosen['regularization_relative']
        rev = None if chosen['reversible'] == 'linear' else chosen['reversible']
    if len(meshes) > 1:
        data.notes.append(f'mesh {mesh} of {", ".join(map(str, meshes))}: {rule} on '
                          f'{how} (metrics search, folds)')
    return _Choice(mesh, rel, rev, problem, blocks, folds, how, tried, info)


def _choose_prior(data, blocks, folds, how, tried, warm_start):
    """Return the weight of the penalty toward the prior of the lowest score (its mesh)."""
    prior = data.prior
    v0, r0, _ = prior.unknowns()
    anchor = np.r_[v0, r0]
    initial, near = None, None
    if warm_start is not None and warm_start.mesh == prior.mesh \
            and warm_start.free_set is not None and len(warm_start.free_set) == len(anchor):
        initial = warm_start.free_set
        near = warm_start.metrics.get('regularization_relative')
    problem = Problem(design(data.x, prior.mesh, data.mode),
                      reversible_columns(data.x, prior.mesh), data.y, blocks, data.fixed,
                      anchor=anchor, initial=initial)
    _, rel, rev = search_prior(problem, blocks, folds, tried, PRIOR_GRID, near)
    data.notes.append(f'penalty toward the prior {rel:g} (relative): the lowest RMS on {how} '
                      '(metrics search)')
    return _Choice(prior.mesh, rel, rev, problem, blocks, folds, how, tried)


def _report(data: _Data, choice: _Choice) -> Fit:
    """Fit the chosen candidate to the whole fitted part; return it with its metrics."""
    u, y, start, split, notes = data.u, data.y, data.start, data.split, data.notes
    mesh, rel, rev, problem = choice.mesh, choice.rel, choice.rev, choice.problem
    fit_count = split - start
    unexcited = data.unexcited[mesh]
    if unexcited > 0.05:
        notes.append(f'warning: unexcited_fraction {unexcited:.2f}: those cells keep the '
                     + ('prior\'s weights' if data.prior is not None else 'smoothness prior'))
    train = [i for i, (lo, hi) in enumerate(choice.blocks) if hi <= split]
    v, r, offset = problem.solve(train, rel, rev)
    hyst, rev_total = float(v.sum()), float(r.sum())
    total = hyst + rev_total
    if not hyst > 0.0:
        raise IdentificationError(
            'the fit found no hysteresis: the actuator is a straight line' if total > 0.0
            else 'singular fit: every weight is zero (does the output fall as the input '
            'rises? then swap the output sign)')
    weights = embed(v / hyst, mesh)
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
        'samples_left_out': int(start - data.lead), 'mesh': mesh, 'mode': data.mode,
        'regularization': float(problem.penalty),
        'regularization_relative': float(rel),
        'reversible': 'linear' if rev is None else 'piecewise',
        'reversible_regularization_relative': None if rev is None else float(rev),
        'reversible_share': rev_total / total,
        'fit_rms': rms(e_fit), 'fit_max_abs': _max(e_fit),
        'validation_rms': rms(e_val), 'validation_max_abs': _max(e_val),
        'baseline_rms': rms(e_line), 'baseline_max_abs': _max(e_line),
        'selection': choice.how, 'search': choice.tried, 'folds': choice.folds_info,
        'holdout': data.held_out,
        'input_range': [u_lo, u_hi], 'output_range': list(out_range),
        'unexcited_fraction': unexcited, 'informed_share': 1.0 - unexcited,
        'prior': data.prior is not None, 'kept_prior': False,
        'prior_validation_rms': None, 'candidate_validation_rms': None,
    }
    judged = metrics['validation_rms'] if len(e_val) else metrics['fit_rms']
    if not judged < metrics['baseline_rms']:
        notes.append(f'warning: the model does not beat a straight line (rms {judged:.3e}, '
                     f'the line {metrics["baseline_rms"]:.3e}): the data may not show '
                     'hysteresis, or need another --mesh or --mode')
    free = problem.free_sets[tuple(train), rel, rev]
    return Fit(weights, reversible, mesh, data.mode, (u_lo, u_hi), out_range,
               metrics['regularization'], start - data.lead, split - data.lead, prediction,
               metrics, notes, free)


def _judge(data: _Data, prior: Prior, fit: Fit, problem: Problem) -> Fit:
    """
    Return ``fit``, or the prior's model if that predicts the judged samples better.

    Judged on the held-out end; without one on the k-fold scoring blocks (the
    candidate's score there against the prior's RMS on the same samples).
    """
    u, y, start, split = data.u, data.y, data.start, data.split
    own = problem.predict(prior.unknowns(), start, len(u))
    mesh = prior.mesh
    m = fit.metrics
    if split < len(u):
        prior_rms, candidate = rms(y[split:] - own[split - start:]), m['validation_rms']
        where = f'the held-out {len(u) - split} samples'
    else:
        prior_rms = rms(y[start:split] - own[:split - start])
        candidate = min(c['validation_rms'] for c in m['search'])
        where = f'the {m["selection"]}'
    m['prior_validation_rms'], m['candidate_validation_rms'] = prior_rms, candidate
    if candidate <= prior_rms:
        fit.notes.append(f'the fit predicts {where} with rms {candidate:.3e}, the prior '
                         f'{prior_rms:.3e}: the fit is returned')
        return fit
    fit.notes.append(f'kept the prior: the fit predicts {where} worse (rms {candidate:.3e}) '
                     f'than the prior (rms {prior_rms:.3e})')
    e_fit, e_val = y[start:split] - own[:split - start], y[split:] - own[split - start:]
    m.update({'kept_prior': True, 'validation_rms': rms(e_val),
              'validation_max_abs': _max(e_val), 'fit_rms': rms(e_fit),
              'fit_max_abs': _max(e_fit), 'output_range': list(prior.output_range),
              'reversible_share': 0.0 if prior.reversible is None
              else float(prior.reversible.sum()),
              'reversible': 'piecewise' if prior.reversible is not None
              and len(prior.reversible) > 1 else 'linear'})
    return Fit(prior.weights, prior.reversible, mesh, prior.mode, prior.input_range,
               prior.output_range, fit.regularization, fit.start, fit.split, own, m, fit.notes,
               fit.free_set)
