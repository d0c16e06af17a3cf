"""
Synthetic actuators and their records: stand-ins for a measured plant.

Plants of known density, read as an identification run reads a real one, so that an
identified model can be held against the truth: a density that is neither uniform nor
one Gaussian (:func:`plant_density`), a nearly-linear magnet read at a few settled
setpoints (:func:`magnet`), and a sparse quasi-static campaign of runs with minor loops
of two plant families (:func:`campaign`, :data:`FAMILIES`).  The benchmarks of
``scripts/`` and the tests identify them.
"""

import numpy as np
from numpy.typing import NDArray

from ..core import density
from ..core.plant import Plant
from ..core.preisach import PreisachModel

__all__ = ['CAMPAIGN_INPUT', 'CAMPAIGN_NOISE', 'CAMPAIGN_RANGE', 'FAMILIES', 'MAGNET_NOISE',
           'MAGNET_RANGE', 'campaign', 'magnet', 'plant_density']

#: The magnet's output range (tesla m, say) and noise std (1e-4 of the range).
MAGNET_RANGE, MAGNET_NOISE = (-2.5, 2.5), 5e-4

#: The campaign's input range (A), output range (T) and noise std (T): a unipolar magnet.
CAMPAIGN_INPUT, CAMPAIGN_RANGE, CAMPAIGN_NOISE = (0.0, 300.0), (0.02, 1.22), 4e-4

#: The campaign's plant families: reversible share, loop centre and covariance, noise std.
FAMILIES = {
    'magnet': (0.9, (0.06, -0.06), ((0.1, 0.095), (0.095, 0.1)), CAMPAIGN_NOISE),
    'actuator': (0.5, (0.25, -0.2), ((0.08, 0.05), (0.05, 0.08)), 2.5 * CAMPAIGN_NOISE),
}


def plant_density(n: int, variant: int = 0) -> NDArray[np.floating]:
    """Return a two-Gaussian mixture plus a reversible diagonal part on mesh ``n``."""
    shift = 0.15 * variant
    w = (0.6 * density.gaussian(n, (0.3 - shift, -0.3), ((0.05, 0.02), (0.02, 0.05)))
         + 0.25 * density.gaussian(n, (-0.2, -0.5 + shift), ((0.03, 0.0), (0.0, 0.03))))
    c = density.centers(n)
    diag = np.exp(-c * c / 0.3)
    w = w + 0.15 * np.diag(diag / diag.sum())
    return density.validate(w)


def magnet(seed: int = 0) -> tuple[PreisachModel, NDArray[np.floating], NDArray[np.floating]]:
    """
    Return ``(model, u, y)``: a nearly-linear magnet and its quasi-static record.

    95 % of the output range is reversible (a slightly curved ``R``, steeper at
    the middle), the rest a thin Gaussian loop near the diagonal (mesh 80,
    continuous); six runs between -a and a (a = 2, 1.5, 2, 1, 2, 1.8 of an input
    range [-2, 2]) in 16 setpoints per ramp, one sample each, 190 samples, with
    output noise of std :data:`MAGNET_NOISE` (1e-4 of the range).
    """
    n = 80
    w = density.gaussian(n, (0.02, -0.02), ((0.02, 0.0), (0.0, 0.02)))
    shape = 1.0 + 0.3 * np.cos(np.pi * density.centers(n))
    model = PreisachModel(w, 'continuous', (-2.0, 2.0), MAGNET_RANGE,
                          reversible=0.95 * shape / shape.sum())
    steps: list[float] = []
    for a in (2.0, 1.5, 2.0, 1.0, 2.0, 1.8):
        ramp = np.linspace(-a, a, 17)
        steps += list(ramp[:-1]) + list(ramp[::-1][:-1])
    u = np.array(steps[:190])
    y = model.run(u) + np.random.default_rng(seed).normal(0.0, MAGNET_NOISE, len(u))
    return model, u, y


def campaign(seed: int = 0, runs: int = 6, family: str = 'magnet'
             ) -> tuple[Plant, NDArray[np.floating], NDArray[np.floating], list[int]]:
    """
    Return ``(plant, u, y, firsts)``: a magnet-like plant and a quasi-static campaign.

    The plant (:class:`~preisach_ff.core.plant.Plant`, mesh 80, continuous) of
    ``family`` (:data:`FAMILIES`): ``magnet``, 90 % of the output range
    reversible (steeper at mid-current, the iron saturating at the ends), the
    rest a narrow loop spread along the diagonal (a low coercive field), output
    noise of std :data:`CAMPAIGN_NOISE`; ``actuator``, 50 % reversible, a wide
    loop off the diagonal, 2.5 times the noise.  Each
    of ``runs`` runs starts at the lowest current and cycles the major loop in
    8 to 12 setpoints a ramp, with a minor loop of 3 to 5 steps of 1-3 % of the
    range at a random level, on the falling branch (even runs) or the rising one
    (odd runs); one settled reading a setpoint.  ``firsts`` are the first
    samples of the runs.
    """
    share, centre, spread, noise = FAMILIES[family]
    rng = np.random.default_rng(seed)
    n = 80
    w = density.gaussian(n, centre, spread)
    c = density.centers(n)
    shape = 1.0 + 0.6 * np.cos(0.5 * np.pi * c)
    model = PreisachModel(w, 'continuous', CAMPAIGN_INPUT, CAMPAIGN_RANGE,
                          reversible=share * shape / shape.sum())
    lo, hi = CAMPAIGN_INPUT
    span = hi - lo
    setpoints: list[float] = []
    firsts: list[int] = []
    for k in range(runs):
        steps = int(rng.integers(8, 13))
        level = lo + span * rng.uniform(0.25, 0.8)
        step = span * rng.uniform(0.01, 0.03)
        count = int(rng.integers(3, 6))
        minor = level + step * np.r_[np.arange(1, count + 1), np.arange(count - 1, -count - 1, -1),
                                     np.arange(1 - count, 1)]

        def ramp(a: float, b: float) -> NDArray[np.floating]:
            return np.linspace(a, b, max(2, int(round(abs(b - a) / span * steps)) + 1))[1:]
        if k % 2 == 0:
            path = [np.linspace(lo, hi, steps + 1), ramp(hi, level), minor, ramp(level, lo)]
        else:
            path = [np.r_[lo, ramp(lo, level)], minor, ramp(level, hi), ramp(hi, lo)]
        firsts.append(len(setpoints))
        setpoints += np.concatenate(path).tolist()
    u = np.array(setpoints)
    plant = Plant(model, noise_std=noise, seed=seed)
    y = np.array([plant.step(float(k), uk) for k, uk in enumerate(u.tolist())])
    return plant, u, y, firsts
