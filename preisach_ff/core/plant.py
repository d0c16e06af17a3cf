"""
Simulated hysteretic actuator, the plant ``y = f[u]`` of eq. (1) (section V).

The plant is a Preisach model (possibly another density, mesh or mode than the
compensator's, to study model mismatch), with an optional first-order lag on
its input (driver bandwidth) and additive Gaussian output noise.  The lag and
the model step run in :func:`preisach_ff.core.kernels.plant_step`, for every
channel of a :class:`PlantBank` in one call; a :class:`Plant` is a view on one
row of its bank's arrays (see :mod:`.bank`).
"""

import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .bank import Bank, Channel
from .kernels import (PCFG_NOISE, PCFG_TAU, PCFG_U_DIFF, PCFG_U_SUM, PCFG_Y_HALF, PCFG_Y_MID,
                      PSTATE_HELD, PSTATE_INPUT, PSTATE_T)
from .preisach import PreisachModel

__all__ = ['Plant', 'PlantBank']

#: The columns of ``pstate`` in the order of a snapshot: input, time, held command.
_STATE = [PSTATE_INPUT, PSTATE_T, PSTATE_HELD]


class Plant(Channel):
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

    def __init__(self, model: PreisachModel, lag_time_constant: float = 0.0,
                 noise_std: float = 0.0, seed: int = 0) -> None:
        if not (lag_time_constant >= 0.0 and noise_std >= 0.0):
            raise ValueError('lag_time_constant and noise_std must be >= 0')
        super().__init__(model, kernels.plant_arrays(1))
        self.lag_time_constant, self.noise_std, self.seed = (
            float(lag_time_constant), float(noise_std), int(seed))
        u_mid, u_half, y_mid, y_half = model.normalize()
        cfg = self._pcfg[0]
        cfg[PCFG_TAU], cfg[PCFG_NOISE] = self.lag_time_constant, self.noise_std
        cfg[PCFG_U_SUM], cfg[PCFG_U_DIFF] = 2.0 * u_mid, 2.0 * u_half
        cfg[PCFG_Y_MID], cfg[PCFG_Y_HALF] = y_mid, y_half
        self._u1, self._y1 = np.zeros(1), np.zeros(1)
        self._initial_memory = model.snapshot()
        self.reset()

    def _bind(self, rows, k):
        """Become the view on row k of ``(pcfg, pstate)``, its own or its bank's."""
        super()._bind(rows, k)
        self._pcfg, self._pstate = rows

    def apply_swap(self, plan: dict[str, Any]) -> None:
        """Take the new model (its output its own value for the memory: a step)."""
        self._initial_memory = plan['initial']
        u_mid, u_half, y_mid, y_half = self.model.normalize()
        cfg = self._pcfg[self._k]
        cfg[PCFG_U_SUM], cfg[PCFG_U_DIFF] = 2.0 * u_mid, 2.0 * u_half
        cfg[PCFG_Y_MID], cfg[PCFG_Y_HALF] = y_mid, y_half

    @property
    def input(self) -> float:
        """Return the lagged input that drives the hysteresis."""
        return float(self._pstate[self._k, PSTATE_INPUT])

    def reset(self) -> None:
        """Restore the initial memory, the lag state and the noise generator."""
        self.model.restore(self._initial_memory)
        self._rng = np.random.default_rng(self.seed)
        self._pstate[self._k, _STATE] = self.model.input, math.nan, math.nan

    def step(self, t: float, u: float) -> float:
        """Apply command ``u`` at time ``t``; return the output ``y`` (with noise)."""
        t, u = float(t), float(u)
        if not (math.isfinite(t) and math.isfinite(u)):
            raise ValueError(f'plant command must be finite, got t={t!r}, u={u!r}')
        self._u1[0] = u
        kernels.plant_step(*self.model.arrays, self._pcfg, self._pstate, self._k, self._k + 1,
                           t, self._u1, self._y1)
        y = float(self._y1[0])
        if self.noise_std > 0.0:
            y += self._rng.normal(0.0, self.noise_std)
        return y

    def snapshot(self) -> dict[str, Any]:
        """Memory, lag state and noise generator state as a JSON-serializable dict."""
        inp, t, held = self._pstate[self._k, _STATE].tolist()
        return {'model': self.model.snapshot(), 'input': inp,
                't': None if math.isnan(t) else t, 'held': None if math.isnan(held) else held,
                'rng': self._rng.bit_generator.state}

    def check_snapshot(self, state: Mapping[str, Any]
                       ) -> tuple[Any, list[float], np.random.Generator]:
        """Check a :meth:`snapshot` against this plant; return the parsed state."""
        try:
            model = self.model.check_snapshot(state['model'])
            values = [math.nan if state[k] is None else float(state[k])
                      for k in ('input', 't', 'held')]
            rng = np.random.default_rng()
            rng.bit_generator.state = state['rng']
        except (KeyError, TypeError) as err:
            raise ValueError(f'not a Plant snapshot: {err!r}') from None
        if not math.isfinite(values[0]) or any(math.isinf(v) for v in values):
            raise ValueError('snapshot holds a missing or non-finite input, time or command')
        return model, values, rng

    def restore_checked(self, parsed: tuple[Any, list[float], np.random.Generator]) -> None:
        """Restore the state that :meth:`check_snapshot` returned (no checks)."""
        model, self._pstate[self._k, _STATE], self._rng = parsed
        self.model.restore_checked(model)


class PlantBank(Bank[Plant], Mapping[str, Plant]):
    """
    The plants of all channels, a read-only mapping ``{name: Plant}`` in order.

    :meth:`step` drives every channel with one command sample.
    """

    def __init__(self, plants: Mapping[str, Plant]) -> None:
        super().__init__('plant', plants)
        self._pcfg, self._pstate = self._rows
        self._noisy = [(k, p) for k, p in enumerate(self.channels.values())
                       if p.noise_std > 0.0]

    def __getitem__(self, name: str) -> Plant:
        return self.channels[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.channels)

    def __len__(self) -> int:
        return len(self.channels)

    def step(self, t: float, commands: ArrayLike) -> list[float]:
        """Apply one command per channel (in order) at time ``t``; return the outputs."""
        t, u = float(t), np.asarray(commands, dtype=float)
        if u.shape != (len(self.channels),):
            raise ValueError(f'{u.size} commands for {len(self.channels)} channels')
        if not (math.isfinite(t) and np.isfinite(u).all()):
            raise ValueError(f'plant commands must be finite, got t={t!r}, u={u.tolist()}')
        y = np.empty(len(u))
        kernels.plant_step(*self._arrays, self._pcfg, self._pstate, 0, len(u), t, u, y)
        for k, plant in self._noisy:
            y[k] += plant._rng.normal(0.0, plant.noise_std)
        return y.tolist()

    def noise(self, count: int) -> NDArray[np.floating]:
        """Draw the output noise of the next ``count`` samples, shape ``(count, channels)``."""
        out = np.zeros((count, len(self.channels)))
        for k, plant in self._noisy:
            out[:, k] = plant._rng.normal(0.0, plant.noise_std, count)
        return out
