"""
The named options of the core: evaluation modes, initial memories, integration methods.

Plain constants, importable without the compiled kernels (:mod:`.kernels`), so that
the parameter schema (:mod:`preisach_ff.experiment.schema`) and what imports it (the
recorder) load no numerical code; :mod:`.preisach` and :mod:`.compensator` use them.
"""

__all__ = ['MODES', 'INITIAL_STATES', 'METHODS']

#: Evaluation modes of a Preisach model (:class:`~.preisach.PreisachModel`).
MODES = ('discrete', 'continuous')

#: Initial memories of a Preisach model.
INITIAL_STATES = ('negative', 'positive', 'demagnetized')

#: Integration methods of the compensator (:class:`~.compensator.Compensator`).
METHODS = ('explicit', 'implicit', 'inverse')
