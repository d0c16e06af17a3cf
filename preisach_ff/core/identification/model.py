"""
An identified model: its fields as the compensator's model keys give them (ROS-free).

:class:`Model` is what a fit returns (:class:`~.fit.Fit`) and a prior holds
(:class:`~.prior.Prior`); it turns itself into the operator the loop runs
(:meth:`Model.preisach_model`, eq. (3) with its reversible part) and into the
parameters-file keys of a compensator or plant (:meth:`Model.model_keys`, the
:data:`~preisach_ff.core.options.MODEL_KEYS`), so that no caller spells either
conversion again.
"""

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..options import MODEL_KEYS

__all__ = ['Model', 'MODEL_KEYS']

Floats = NDArray[np.float64]


@dataclass
class Model:
    """
    A Preisach model with a reversible part, as the compensator's model keys give it.

    ``weights`` follow :mod:`preisach_ff.core.density` on mesh ``mesh`` (``n x n``,
    lower triangle, sum one); ``reversible`` the pieces of ``R`` as shares of the
    output range (:func:`~preisach_ff.core.preisach.check_reversible`; None for
    none); ``mode``, ``input_range`` and ``output_range`` as the compensator's keys.
    """

    weights: Floats
    reversible: Floats | None
    mesh: int
    mode: str
    input_range: tuple[float, float]
    output_range: tuple[float, float]

    def preisach_model(self, initial: str = 'negative') -> Any:
        """
        Return the :class:`~preisach_ff.core.preisach.PreisachModel` of this model.

        ``y = H[u] + R(u)`` on ``input_range`` and ``output_range``, from the
        memory ``initial``; the compiled kernels load on the first call.
        """
        from ..preisach import PreisachModel
        return PreisachModel(self.weights, mode=self.mode, u_range=self.input_range,
                             y_range=self.output_range, initial=initial,
                             reversible=self.reversible)

    def model_keys(self, density: str) -> dict[str, Any]:
        """
        Return the parameters-file keys of this model (:data:`MODEL_KEYS`, in that order).

        ``density`` is the path the weights are saved at (``np.save``); the
        values are plain Python numbers and lists, as a ROS 2 parameters file
        holds them (``reversible: [0.0]`` for none).
        """
        values = {'density': density, 'mesh': int(self.mesh), 'mode': str(self.mode),
                  'reversible': [0.0] if self.reversible is None else
                  [float(v) for v in self.reversible],
                  'input_range': [float(v) for v in self.input_range],
                  'output_range': [float(v) for v in self.output_range]}
        return {key: values[key] for key in MODEL_KEYS}
