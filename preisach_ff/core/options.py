"""
The named options of the core: evaluation modes, initial memories, integration methods.

Plain constants, importable without the compiled kernels (:mod:`.kernels`), so that
the parameter schema (:mod:`preisach_ff.experiment.schema`) and what imports it (the
recorder) load no numerical code; :mod:`.preisach` and :mod:`.compensator` use them.
Also the columns of the two counter arrays that compiled kernels update in place and
numba-free code reads: a stamp grid's (``GRID_*``,
:class:`~preisach_ff.experiment.pairing.StampGrid`) and a histogram's sums
(``HISTOGRAM_*``, :class:`~preisach_ff.ros.health.Histogram`).
"""

__all__ = ['MODEL_KEYS', 'MODES', 'INITIAL_STATES', 'METHODS', 'GRID_PERIOD', 'GRID_LAST',
           'GRID_STARTED', 'GRID_LOST', 'GRID_LONGEST', 'GRID_GAPS', 'GRID_REGULAR',
           'GRID_OFF_GRID', 'GRID_COLUMNS', 'GRID_TOLERANCE', 'HISTOGRAM_COUNT',
           'HISTOGRAM_TOTAL', 'HISTOGRAM_MAX', 'HISTOGRAM_COLUMNS']

#: The keys of a Preisach model in a compensator's or plant's parameters (each also as
#: ``<channel>.<key>``): what an identification writes and ``model:=`` takes from its file
#: (:meth:`~.identification.model.Model.model_keys`); the schema's other model parameters
#: (``density_mean``, ``density_cov``, ``initial_state``) describe a built-in density or
#: the start.
MODEL_KEYS = ('density', 'mesh', 'mode', 'reversible', 'input_range', 'output_range')

#: Evaluation modes of a Preisach model (:class:`~.preisach.PreisachModel`).
MODES = ('discrete', 'continuous')

#: Initial memories of a Preisach model.
INITIAL_STATES = ('negative', 'positive', 'demagnetized')

#: Integration methods of the compensator (:class:`~.compensator.Compensator`).
METHODS = ('explicit', 'implicit', 'inverse')

#: Columns of a stamp grid's int64 state: period (ns, 0 while unknown), last stamp (ns),
#: whether there was one (0/1), samples lost, longest run lost, gaps, the steps on the
#: grid in a row (:data:`GRID_TOLERANCE`), the long steps off it (not counted as lost).
(GRID_PERIOD, GRID_LAST, GRID_STARTED, GRID_LOST, GRID_LONGEST, GRID_GAPS, GRID_REGULAR,
 GRID_OFF_GRID) = range(8)
GRID_COLUMNS = 8
#: A stamp step is on a grid of period P when it is within this share of P of a multiple.
GRID_TOLERANCE = 0.05

#: Columns of a histogram's float64 sums: count, total (s), max (s).
HISTOGRAM_COUNT, HISTOGRAM_TOTAL, HISTOGRAM_MAX = range(3)
HISTOGRAM_COLUMNS = 3
