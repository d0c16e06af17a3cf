"""
Inversion-free feedforward hysteresis compensation with a Preisach model (Ruderman, ECC 2023).

The names a notebook needs, loaded on first use (PEP 562): ``import preisach_ff``
imports neither ``rclpy`` nor ``numba``; the compiled kernels load with the first
name that needs them.  Each name is the object of the module that defines it
(e.g. ``preisach_ff.PreisachModel is preisach_ff.core.preisach.PreisachModel``).

Examples
--------
``density``: the hysteron weights on the ``(beta, alpha)`` mesh
(:mod:`preisach_ff.core.density`); every density is normalized to sum to one:

>>> import preisach_ff as pf
>>> w = pf.density.gaussian(40, mean=(0.2, -0.2), cov=((0.15, 0.05), (0.05, 0.15)))
>>> w.shape, round(float(w.sum()), 12)
((40, 40), 1.0)

``PreisachModel``: the operator ``y = H[u]`` of eq. (3); from negative saturation,
positive saturation gives the top of the output range:

>>> model = pf.PreisachModel(pf.density.uniform(40), mode='continuous')
>>> model.step(1.0)
1.0

``Compensator`` and ``CompensatorBank``: ``du/dt = K (r - y*)``, ``y* = H[u]``
(eq. (7)), one channel each, advanced together; a held reference is tracked by
the model output:

>>> comp = pf.Compensator(pf.PreisachModel(pf.density.uniform(40), mode='continuous'),
...                       gain=6000.0, method='implicit')
>>> bank = pf.CompensatorBank({'x': comp})
>>> for k in range(1, 201):
...     _ = bank.update(k * 1e-3, {'x': 0.3})
>>> abs(comp.model_output - 0.3) < 1e-6
True

``Plant``: an actuator with hysteresis (here the same model as the compensator's);
the compensated command makes its output follow the reference:

>>> plant = pf.Plant(pf.PreisachModel(pf.density.uniform(40), mode='continuous'))
>>> abs(plant.step(0.2, comp.command) - 0.3) < 1e-6
True

``load_config`` and ``simulate``: a ROS 2 parameters file (as the nodes read it)
run offline, one column per channel:

>>> params = pf.load_config(pf.packaged_config('demo.yaml'))
>>> params['reference_generator']['duration'] = 0.5
>>> run = pf.simulate(params)
>>> run.channels, run.r.shape
(['actuator'], (501, 1))

``identify``: a density from samples ``(u, y)`` of an actuator, here the plant
above driven by a decaying triangle wave:

>>> import numpy as np
>>> t = np.linspace(0.0, 1.0, 4001)
>>> u = (1.0 - 0.8 * t) * (2.0 / np.pi) * np.arcsin(np.sin(2 * np.pi * 8 * t))
>>> truth = pf.PreisachModel(pf.density.gaussian(20), mode='continuous')
>>> fit = pf.identify(u, truth.run(u), mesh=10)
>>> fit.weights.shape, fit.metrics['validation_max_abs'] < 0.05
((10, 10), True)

``write_run`` and ``read_run``: a run recorded as the nodes publish it
(an MCAP file, what the recorder, ``preisach-ff demo`` and ``simulate`` write) and
back, paired by stamp (any rosbag2 bag reads, mcap or sqlite3):

>>> import tempfile, os
>>> path = os.path.join(tempfile.mkdtemp(), 'run.mcap')
>>> pf.write_run(path, run) == path
True
>>> again = pf.read_run(path)
>>> bool(np.array_equal(again.y, run.y))
True

"""

import importlib

__version__ = '0.2.0'

#: Exported name -> (module, attribute), imported at first access.
_EXPORTS = {
    'density': ('.core.density', None),
    'PreisachModel': ('.core.preisach', 'PreisachModel'),
    'Compensator': ('.core.compensator', 'Compensator'),
    'CompensatorBank': ('.core.compensator', 'CompensatorBank'),
    'Plant': ('.core.plant', 'Plant'),
    'identify': ('.core.identification', 'identify'),
    'load_config': ('.experiment.params_file', 'load_config'),
    'packaged_config': ('.experiment.params_file', 'packaged_config'),
    'simulate': ('.experiment.simulation', 'simulate'),
    'write_run': ('.io.recording', 'write_run'),
    'read_run': ('.io.recording', 'read_run'),
}

__all__ = list(_EXPORTS)


def __getattr__(name):
    """Import an exported name on first access (PEP 562)."""
    try:
        module, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}') from None
    value = importlib.import_module(module, __name__)
    if attribute is not None:
        value = getattr(value, attribute)
    globals()[name] = value
    return value


def __dir__():
    """List the module's attributes with the exported names."""
    return sorted(set(globals()) | set(__all__))
