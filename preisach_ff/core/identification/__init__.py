"""
Identification of a Preisach model with a reversible part from measured data (ROS-free).

Once the memory path of the input is known, the output of the model
``y = H[u] + R(u)`` (eq. (3) plus a reversible part, see
:mod:`preisach_ff.core.preisach`) is linear in its weights:

    y(t) = y_min + sum_c v_c f_c(t) + sum_j r_j phi_j(u(t)),    v_c, r_j >= 0,

where ``f_c`` is the switched-up fraction of mesh cell ``c`` (the relay state in
``discrete`` mode, the share of the cell's part of ``alpha >= beta`` in ``P+`` in
``continuous`` mode) and ``phi_j`` the part of the input's piece ``j`` (of the
mesh's ``M`` pieces of the input range) below ``u``: the slopes of ``R`` are
unknowns of the same fit.  The weights are the non-negative least-squares fit of
the measured output, with the output offset ``y_min`` free, a smoothness penalty
``lambda |L v|^2`` on neighbouring cells (off-diagonal cells with their
off-diagonal neighbours, the diagonal cells along the diagonal) and one of its own
on neighbouring pieces of ``R`` (or ``R`` linear, all ``r_j`` equal).  The mesh,
both penalty weights and the linear or piecewise ``R`` are chosen by the RMS
of constrained (non-negative) fits on samples those fits did not see
(:mod:`.selection`): on a long stream the held-out end of the record, fitted on
the part before it, when that end has at least :data:`CV_SAMPLES` samples, else
(a shorter end, or ``holdout=0``) k-fold blocks of the fitted part, each scored
by the fit to the other blocks; on a sparse record (fewer than
:data:`STREAM_SAMPLES` fitted samples) or one of runs, the runs (or the input's
cycles) left out one at a time, the simplest within a quarter standard error
(:func:`identify`).  No candidate is scored on the samples it was fitted to.

One concern a module:

- :mod:`.rows`: the memory walk of the input and each sample's design row,
  sparse in the Everett table (memory grows with the mesh, not with samples x
  hysterons), the cumulative sums ``g = C v``, the penalty operators, the
  excitation checks (:func:`unexcited_fraction`, :func:`memory_start`);
- :mod:`.nnls`: the non-negative least squares on the normal equations
  (:func:`nnls_gram`, Cholesky up/downdates, warm starts; why not scipy's);
- :mod:`.problem`: one mesh's normal equations per block of samples, the
  penalties, the warm starts across penalties and meshes;
- :mod:`.selection`: blocks, runs and cycles as folds, scores, the search over
  penalties, the rule of a quarter standard error;
- :mod:`.model`: the identified model (:class:`~.model.Model`) as the loop runs
  it (:meth:`~.model.Model.preisach_model`) and as a parameters file holds it
  (:meth:`~.model.Model.model_keys`);
- :mod:`.prior`: a prior model (:class:`Prior`), what a fit of a run that
  switched only part of the plane keeps elsewhere;
- :mod:`.fit`: the entry point, :func:`identify` (check, choose, report) and
  its result :class:`Fit`.

The saved weights follow :mod:`preisach_ff.core.density`: ``weights[i, j]`` for
``alpha = c_i >= beta = c_j``, normalized to sum to one; the reversible part
follows :func:`~preisach_ff.core.preisach.check_reversible` (its pieces as shares
of the output range); the input range maps onto ``[-1, 1]`` and the output range
is ``[y_min, y_min + sum v + sum r]`` (the outputs at negative and positive
saturation).
"""

from .rows import (IdentificationError, cumulate, design, memory_start, reversible_columns,
                   unexcited_fraction)
from .fit import BETWEEN_RUNS, Fit, identify, MAX_UNEXCITED, MIN_SAMPLES
from .nnls import nnls_gram
from .model import Model
from .prior import Prior, PRIOR_GRID
from .selection import (CV_SAMPLES, FOLDS, LAMBDA_GRID, LARGE_MESH, MAX_LEAVE_ONE_OUT, MESHES,
                        REVERSIBLE_GRID, STREAM_SAMPLES)

__all__ = ['IdentificationError', 'Fit', 'identify', 'Model', 'Prior', 'PRIOR_GRID', 'design',
           'cumulate', 'memory_start', 'nnls_gram', 'reversible_columns', 'unexcited_fraction',
           'MIN_SAMPLES', 'MAX_UNEXCITED', 'MESHES', 'LARGE_MESH', 'FOLDS', 'CV_SAMPLES',
           'LAMBDA_GRID', 'REVERSIBLE_GRID', 'BETWEEN_RUNS', 'STREAM_SAMPLES',
           'MAX_LEAVE_ONE_OUT']
