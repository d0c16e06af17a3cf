"""
A prior model: what a fit keeps where the data say nothing (ROS-free).

A recording of an ordinary compensated run (a tracking reference, not an
excitation) switches only part of the Preisach plane.  With a :class:`Prior`
(the model running until now, e.g. the ``identified.yaml`` an earlier
``preisach-ff identify`` wrote) the fit's unknowns are penalized toward the
prior's instead of toward smoothness: ``mu (|v - v0|^2 + |r - r0|^2)``, each
part scaled by the trace of its normal equations, ``mu`` chosen on held-out
samples like the smoothness weight (:data:`PRIOR_GRID`).  A cell the data
never switch has no column in the data, so it keeps the prior's weight exactly
(up to the offset, which is free); a cell they switch often follows the data.
The mesh, the mode and the input range are the prior's.
"""

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from .. import density
from ..options import MODEL_KEYS, MODES
from .model import Model
from .rows import IdentificationError

__all__ = ['Model', 'Prior', 'PRIOR_GRID']

#: Weights of the penalty toward the prior tried, relative to trace(H) / unknowns of the
#: normal equations (cells and pieces of ``R`` each by their own part).
PRIOR_GRID = tuple(10.0 ** k for k in range(-6, 3))

Floats = NDArray[np.float64]


@dataclass
class Prior(Model):
    """A model a fit keeps where the data say nothing (module docstring); checked."""

    def __post_init__(self) -> None:
        """Check the fields (IdentificationError with the reason)."""
        if self.mode not in MODES:
            raise IdentificationError(f'prior mode must be one of {MODES}, got {self.mode!r}')
        if isinstance(self.mesh, bool) or int(self.mesh) != self.mesh or self.mesh < 1:
            raise IdentificationError(f'prior mesh must be a positive integer, got {self.mesh}')
        if np.shape(self.weights) != (self.mesh, self.mesh):
            raise IdentificationError(f'prior weights have the shape {np.shape(self.weights)}, '
                                      f'not ({self.mesh}, {self.mesh}) of its mesh')
        for what, (lo, hi) in (('input_range', self.input_range),
                               ('output_range', self.output_range)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise IdentificationError(f'prior {what} must be two finite numbers with '
                                          f'min < max, got {[lo, hi]}')

    @classmethod
    def from_model(cls, keys: Mapping[str, Any]) -> 'Prior':
        """
        Return the prior of a model's keys (``density`` already loaded as weights).

        ``keys`` holds ``density`` (an ``m x m`` array; resampled onto ``mesh`` when
        ``m != mesh``, each region keeping its weight, as the nodes do), ``mesh``,
        ``mode``, ``reversible`` (a list of pieces, ``[0.0]`` for none),
        ``input_range`` and ``output_range`` (two numbers each).
        """
        from ..preisach import check_reversible
        missing = [k for k in MODEL_KEYS if k not in keys]
        if missing:
            raise IdentificationError(f'prior model lacks {", ".join(missing)}')
        mesh = keys['mesh']
        try:
            w = density.validate(keys['density'])
            if w.shape[0] != mesh:
                w = density.resample(w, mesh)
            rev = check_reversible(keys['reversible'])
        except (TypeError, ValueError) as err:
            raise IdentificationError(f'prior model: {err}') from None
        ranges = []
        for what in ('input_range', 'output_range'):
            given = [float(v) for v in keys[what]]
            if len(given) != 2:
                raise IdentificationError(f'prior {what} must be two numbers, got {given}')
            ranges.append((given[0], given[1]))
        return cls(np.array(w, dtype=float), None if rev is None else np.array(rev, float),
                   mesh, str(keys['mode']), ranges[0], ranges[1])

    @classmethod
    def of(cls, model: Model) -> 'Prior':
        """Return the prior of a model, e.g. of a :class:`~.fit.Fit` (the running model)."""
        (a, b), (c, d) = model.input_range, model.output_range
        return cls(model.weights, model.reversible, model.mesh, model.mode,
                   (float(a), float(b)), (float(c), float(d)))

    def unknowns(self) -> tuple[Floats, Floats, float]:
        """
        Return ``(v0, r0, y0)``: the fit's unknowns of this model (module doc).

        ``v0`` the cell weights (flat lower triangle, output units), ``r0`` the
        increments of ``R`` over the mesh's ``mesh`` pieces (the prior's pieces
        resampled: ``R`` is linear on each), ``y0`` the output at negative
        saturation.
        """
        span = self.output_range[1] - self.output_range[0]
        rho = 0.0 if self.reversible is None else float(self.reversible.sum())
        v0 = (1.0 - rho) * span * self.weights[np.tril_indices(self.mesh)]
        r0 = np.zeros(self.mesh)
        if self.reversible is not None:
            own = density.edges(len(self.reversible))
            cumulative = np.interp(density.edges(self.mesh), own,
                                   np.r_[0.0, np.cumsum(self.reversible)])
            r0 = span * np.diff(cumulative)
        return v0, r0, float(self.output_range[0])
