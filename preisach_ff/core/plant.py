"""
Simulated hysteretic actuator, the plant ``y = f[u]`` of eq. (1) (section V).

The plant is a Preisach model (possibly another density, mesh or mode than the
compensator's, to study model mismatch), with an optional first-order lag on
its input (driver bandwidth) and additive Gaussian output noise.
"""

import math

import numpy as np

__all__ = ['Plant']


class Plant:
    """
    Hysteresis plant driven by command samples.

    Parameters
    ----------
    model : PreisachModel
        The plant's hysteresis.
    lag_time_constant : float
        Time constant ``tau`` (s) of the first-order input lag; 0 applies each
        command at once.  Commands are held between samples (zero-order hold), so
        the lag is integrated exactly.
    noise_std : float
        Standard deviation of additive output noise.
    seed : int
        Seed of the noise generator.

    """

    def __init__(self, model, lag_time_constant=0.0, noise_std=0.0, seed=0):
        if not (lag_time_constant >= 0.0 and noise_std >= 0.0):
            raise ValueError('lag_time_constant and noise_std must be >= 0')
        self.model = model
        self.lag_time_constant, self.noise_std, self.seed = (
            float(lag_time_constant), float(noise_std), int(seed))
        self._initial_memory = model.snapshot()
        self.reset()

    def reset(self):
        """Restore the initial memory, the lag state and the noise generator."""
        self.model.restore(self._initial_memory)
        self._rng = np.random.default_rng(self.seed)
        self._t = None
        self._held = None
        self.input = self.model.input

    def step(self, t, u):
        """Apply command ``u`` at time ``t``; return the output ``y`` (with noise)."""
        t, u = float(t), float(u)
        if not (math.isfinite(t) and math.isfinite(u)):
            raise ValueError(f'plant command must be finite, got t={t!r}, u={u!r}')
        tau = self.lag_time_constant
        if tau == 0.0 or self._t is None:
            self.input = u
        elif t > self._t:
            self.input += (1.0 - math.exp(-(t - self._t) / tau)) * (self._held - self.input)
        self._t, self._held = t, u
        y = self.model.step(self.input)
        if self.noise_std > 0.0:
            y += self._rng.normal(0.0, self.noise_std)
        return y
