"""
Inversion-free feedforward hysteresis compensator (paper section IV).

The compensator is the integral loop of Fig. 9 with the Preisach model in its
feedback path, eq. (7)::

    du/dt = K (r - y*),    y* = H[u]

so that for a high gain ``K`` the loop error ``e = r - y*`` vanishes and ``u``
becomes the inverse of the modelled hysteresis, without inverting the model.
The reference arrives as samples ``(t_k, r_k)`` and is taken as linear between
them; advancing from ``t_{k-1}`` to ``t_k`` ends with ``u_k`` consistent with
``r_k``.

The three methods:

``explicit``
    Forward Euler in internal steps ``h <= max_step`` (the paper's scheme); the
    linearized loop is stable for ``K h A+ < 2`` (eq. (8) discretized), which is
    checked against the model's ``max_slope()``.
``implicit``
    Backward Euler over each interval, ``u_k + dt K H[u_k] = u_{k-1} + dt K r_k``,
    solved exactly on the model's monotone branch; stable for any ``K dt``.

``inverse``
    The ``K -> inf`` limit, ``u_k = H^-1(r_k)`` on the present branch, as a
    baseline.

A model with a reversible part, ``y* = H[u] + R(u)``, needs nothing else: the
loop integrates the whole output, the implicit solve walks ``H + R`` and the
explicit bound takes the largest slope of ``H + R``.


The integrator is clamped to the command limits intersected with the model's
input range (beyond that range the model is saturated, so integrating further
would only wind up); tracking resumes as soon as the reference is reachable.

All three run in :func:`preisach_ff.core.kernels.update`, over every channel of
a :class:`CompensatorBank` in one call; a :class:`Compensator` is a view on one
row of its bank's arrays (or of its own, before it joins a bank; see
:mod:`.bank`).
"""

import math
from typing import Any, Mapping, Sequence, TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .bank import Bank, Channel
from .kernels import (CFG_GAIN, CFG_METHOD, CFG_STEP, CFG_U_HALF, CFG_U_HI, CFG_U_LO, CFG_U_MID,
                      CFG_X_HI, CFG_X_LO, CFG_Y_HALF, CFG_Y_MID, CFG_RAMP, INTEG_D, INTEG_R,
                      INTEG_T, INTEG_U, INTEG_Y)
from .options import METHODS
from .preisach import PreisachModel

if TYPE_CHECKING:
    from .plant import PlantBank

__all__ = ['Compensator', 'CompensatorBank', 'InvalidSetting', 'METHODS', 'stable_step']

_CODES = {'explicit': kernels.EXPLICIT, 'implicit': kernels.IMPLICIT,
          'inverse': kernels.INVERSE}
#: The columns of ``integ`` in the order of a parsed snapshot: u, y*, r, t.
_STATE = [INTEG_U, INTEG_Y, INTEG_R, INTEG_T]


def stable_step(gain: float, slope: float) -> float:
    """Largest forward-Euler step ``h`` with ``K h A+ < 2`` (0 slope: unbounded)."""
    return math.inf if gain * slope == 0.0 else 2.0 / (gain * slope)


class InvalidSetting(ValueError):
    """
    A compensator setting out of range or unstable.

    ``setting`` names it (``gain``, ``method``, ``max_step``, ``command_limits``
    or ``initial_command``), so callers can point at the parameter.
    """

    def __init__(self, setting: str, message: str) -> None:
        super().__init__(message)
        self.setting = setting


def _finite(name, value):
    value = float(value)
    if not math.isfinite(value):
        raise InvalidSetting(name, f'{name} must be finite, got {value!r}')
    return value


class Compensator(Channel):
    """
    One channel of the feedforward compensator ``u = K int(r - y*) dt`` (eq. (7)).

    Parameters
    ----------
    model : PreisachModel
        The hysteresis model ``H`` in the feedback path; the compensator owns its
        memory from now on.
    gain : float
        Integral gain ``K > 0`` (1/s).
    method : {'explicit', 'implicit', 'inverse'}
        Integration scheme, see the module docstring.
    max_step : float
        Largest internal step ``h`` of the explicit method (s).
    limits : (float, float), optional
        Command limits ``[u_min, u_max]``; default the model's input range.
    initial_command : float
        The integrator's initial value ``u0``; the model is driven to it from its
        initial memory at :meth:`reset`.

    """

    def __init__(self, model: PreisachModel, gain: float, method: str = 'explicit',
                 max_step: float = 1e-5, limits: Sequence[float] | None = None,
                 initial_command: float = 0.0) -> None:
        if not isinstance(model, PreisachModel):
            raise TypeError('model must be a PreisachModel')
        super().__init__(model, kernels.compensator_arrays(1))
        self._initial_memory = model.snapshot()
        self._scale = model.normalize()       # u = u_mid + u_half x, y = y_mid + y_half Y
        self._r1 = np.zeros(1)
        self._ready = False
        self.configure(gain=gain, method=method, max_step=max_step,
                       limits=model.u_range if limits is None else limits)
        self._u0 = _finite('initial_command', initial_command)
        self._ready = True
        self.reset()

    def _bind(self, rows, k):
        """Become the view on row k of ``(cfg, integ)``, its own or its bank's."""
        super()._bind(rows, k)
        self._cfg, self._integ = rows

    # ------------------------------------------------------------------ configuration
    @property
    def gain(self) -> float:
        """Integral gain ``K``."""
        return self._gain

    @property
    def method(self) -> str:
        """Integration method name."""
        return self._method

    @property
    def max_step(self) -> float:
        """Largest explicit internal step ``h``."""
        return self._max_step

    @property
    def limits(self) -> tuple[float, ...]:
        """Command limits ``(u_min, u_max)`` as configured."""
        return self._limits

    def check(self, gain: float | None = None, method: str | None = None,
              max_step: float | None = None, limits: Sequence[float] | None = None,
              model: PreisachModel | None = None
              ) -> tuple[float, str, float, tuple[float, ...]]:
        """
        Validate a configuration change without applying it.

        Returns the resulting ``(gain, method, max_step, limits)``; raises
        ``ValueError`` with the reason when it is out of range or, for the explicit
        method, unstable (``K h A+ >= 2``).  ``model``: check against that model
        instead of the running one (a swap).
        """
        model = self.model if model is None else model
        gain = self._gain if gain is None else _finite('gain', gain)
        method = self._method if method is None else method
        max_step = self._max_step if max_step is None else _finite('max_step', max_step)
        limits = self._limits if limits is None else tuple(
            _finite('command_limits', v) for v in limits)
        if gain <= 0.0:
            raise InvalidSetting('gain', f'gain K must be > 0, got {gain!r}')
        if method not in METHODS:
            raise InvalidSetting('method', f'method must be one of {METHODS}, got {method!r}')
        if max_step <= 0.0:
            raise InvalidSetting('max_step', f'max_step must be > 0, got {max_step!r}')
        if len(limits) != 2 or not limits[0] < limits[1]:
            raise InvalidSetting('command_limits', 'command_limits must be [min, max] '
                                 f'with min < max, got {list(limits)}')
        lo, hi = model.u_range
        if limits[1] <= lo or limits[0] >= hi:
            raise InvalidSetting('command_limits', f'command_limits {list(limits)} do not '
                                 f'overlap the model input range {[lo, hi]}')
        slope = model.max_slope()
        if method == 'explicit' and gain * max_step * slope >= 2.0:
            raise InvalidSetting('max_step', (
                f'explicit method unstable: K * h * max_slope = {gain:g} * {max_step:g} * '
                f'{slope:g} = {gain * max_step * slope:g} >= 2; the largest stable step '
                f'for K = {gain:g} is h < {stable_step(gain, slope):.6g} s '
                '(or use method implicit)'))
        return gain, method, max_step, limits

    def configure(self, gain: float | None = None, method: str | None = None,
                  max_step: float | None = None, limits: Sequence[float] | None = None
                  ) -> None:
        """Apply a validated configuration change (see :meth:`check`)."""
        self._gain, self._method, self._max_step, self._limits = self.check(
            gain, method, max_step, limits)
        lo, hi = self.model.u_range
        self._lo, self._hi = max(self._limits[0], lo), min(self._limits[1], hi)
        u_mid, u_half, y_mid, y_half = self._scale
        cfg = self._cfg[self._k]
        cfg[CFG_METHOD] = _CODES[self._method]
        cfg[CFG_GAIN], cfg[CFG_STEP] = self._gain, self._max_step
        cfg[CFG_U_LO], cfg[CFG_U_HI] = self._lo, self._hi
        cfg[CFG_X_LO], cfg[CFG_X_HI] = (self._lo - u_mid) / u_half, (self._hi - u_mid) / u_half
        cfg[CFG_U_MID], cfg[CFG_U_HALF], cfg[CFG_Y_MID], cfg[CFG_Y_HALF] = (u_mid, u_half,
                                                                            y_mid, y_half)
        if self._ready and not self._lo <= self.command <= self._hi:
            u = min(max(self.command, self._lo), self._hi)
            self._integ[self._k, INTEG_U], self._integ[self._k, INTEG_Y] = u, self.model.step(u)

    # ------------------------------------------------------------------ state
    @property
    def command(self) -> float:
        """Return the present command ``u``."""
        return float(self._integ[self._k, INTEG_U])

    @property
    def model_output(self) -> float:
        """Return the model output ``y* = H[u]``."""
        return float(self._integ[self._k, INTEG_Y])

    @property
    def error(self) -> float:
        """Return the loop error ``e = r - y*`` at the last reference sample."""
        return float(self._integ[self._k, INTEG_R] - self._integ[self._k, INTEG_Y])

    @property
    def time(self) -> float | None:
        """Time of the last reference sample, or None before the first."""
        t = float(self._integ[self._k, INTEG_T])
        return None if math.isnan(t) else t

    @property
    def saturated(self) -> bool:
        """Whether the command sits at a limit."""
        return self.command <= self._lo or self.command >= self._hi

    def reset(self) -> None:
        """Restore the initial model memory and the initial command ``u0``."""
        self.model.restore(self._initial_memory)
        u = min(max(self._u0, self._lo), self._hi)
        y = self.model.step(u)
        self._integ[self._k, _STATE] = u, y, y, math.nan
        self._integ[self._k, INTEG_D] = 0.0

    @property
    def transfer_offset(self) -> float:
        """Return the part ``d`` of the last swap's output step not yet taken over (0: none)."""
        return float(self._integ[self._k, INTEG_D])

    def check_swap(self, model: PreisachModel, transfer_time: float = 1.0,
                   **settings: Any) -> dict[str, Any]:
        """
        Check a swap to ``model``; return the plan (see :meth:`CompensatorBank.swap`).

        The model takes over the memory; the settings must hold with it
        (:meth:`check`) and the present command must lie in its input range
        (within the limits), or the command would jump.  ``transfer_time`` (s,
        ``>= 0``) is how long the loop takes to move from the old model's output
        to the new one's; ``settings`` (``gain``, ``method``, ``max_step``,
        ``limits``) change with the model.
        """
        transfer_time = float(transfer_time)
        if not transfer_time >= 0.0 or math.isinf(transfer_time):
            raise InvalidSetting('swap_time', f'transfer time must be finite and >= 0, got '
                                 f'{transfer_time!r}')
        gain, method, max_step, limits = self.check(model=model, **settings)
        lo, hi = model.u_range
        lo, hi = max(limits[0], lo), min(limits[1], hi)
        u = self.command
        if not lo - 1e-12 * (hi - lo) <= u <= hi + 1e-12 * (hi - lo):
            raise InvalidSetting('input_range', f'the present command {u:.6g} lies outside '
                                 f'the new model\'s input range within the command limits '
                                 f'{[lo, hi]}: the command would jump')
        plan = super().check_swap(model)
        plan.update(transfer_time=transfer_time, settings={
            'gain': gain, 'method': method, 'max_step': max_step, 'limits': limits})
        return plan

    def apply_swap(self, plan: dict[str, Any]) -> None:
        """Take the new model: output ``y*`` its value, the loop moving over to it."""
        self._initial_memory = plan['initial']
        self._scale = self.model.normalize()
        self.configure(**plan['settings'])
        integ = self._integ[self._k]
        d = float(integ[INTEG_D] + integ[INTEG_Y] - plan['output'])
        time_ = plan['transfer_time']
        if time_ == 0.0 or d == 0.0:
            d = 0.0
        integ[INTEG_Y], integ[INTEG_D] = plan['output'], d
        self._cfg[self._k, CFG_RAMP] = abs(d) / time_ if d else 0.0

    def resync(self) -> None:
        """Forget the last sample time: the next sample holds the command (a gap)."""
        self._integ[self._k, INTEG_T] = math.nan

    def snapshot(self) -> dict[str, Any]:
        """Integrator and model memory as a plain JSON-serializable dict."""
        out: dict[str, Any] = {'u': self.command, 'y': self.model_output,
                               'r': float(self._integ[self._k, INTEG_R]), 't': self.time,
                               'model': self.model.snapshot()}
        if self.transfer_offset:
            out['transfer'] = [self.transfer_offset, float(self._cfg[self._k, CFG_RAMP])]
        return out

    def check_snapshot(self, state: Mapping[str, Any]
                       ) -> tuple[Any, tuple[float, ...], tuple[float, float]]:
        """Check a :meth:`snapshot` against this channel; return the parsed state."""
        try:
            model = self.model.check_snapshot(state['model'])
            u, y, r = float(state['u']), float(state['y']), float(state['r'])
            t = math.nan if state['t'] is None else float(state['t'])
            d, ramp = (float(v) for v in state.get('transfer', (0.0, 0.0)))
        except (KeyError, TypeError) as err:
            raise ValueError(f'not a Compensator snapshot: {err!r}') from None
        if not all(math.isfinite(v) for v in (u, y, r, d, ramp)) or math.isinf(t):
            raise ValueError('snapshot holds a non-finite command, output, reference or time')
        return model, (u, y, r, t), (d, abs(ramp))

    def restore_checked(self, parsed: tuple[Any, tuple[float, ...], tuple[float, float]]
                        ) -> None:
        """Restore the state that :meth:`check_snapshot` returned (no checks)."""
        model, self._integ[self._k, _STATE], transfer = parsed
        self._integ[self._k, INTEG_D], self._cfg[self._k, CFG_RAMP] = transfer
        self.model.restore_checked(model)

    # ------------------------------------------------------------------ the loop
    def update(self, t: float, r: float) -> float:
        """
        Advance the loop to the reference sample ``(t, r)``; return the command ``u``.

        The first sample (and the first after :meth:`resync`) only sets the time
        base and holds the command.  Raises ``ValueError`` for a non-finite ``r`` or
        ``t``, or ``t`` not after the previous sample, and then changes nothing.
        """
        t, r = float(t), float(r)
        if not (math.isfinite(t) and math.isfinite(r)):
            raise ValueError(f'reference sample must be finite, got t={t!r}, r={r!r}')
        last = self._integ[self._k, INTEG_T]
        if not t > last and not math.isnan(last):
            raise ValueError(f'sample time {t!r} is not after the previous {float(last)!r}')
        self._r1[0] = r
        kernels.update(*self.model.arrays, self._cfg, self._integ, self._k, self._k + 1, t,
                       self._r1)
        return float(self._integ[self._k, INTEG_U])


class CompensatorBank(Bank[Compensator]):
    """
    Independent compensator channels, each with its own model, gain and limits.

    The channels' memories and integrators are rows of shared arrays (the
    distinct densities' tables stacked once, see :class:`~.bank.Bank`), advanced
    together by one compiled call per sample.
    """

    def __init__(self, channels: Mapping[str, Compensator]) -> None:
        super().__init__('compensator', channels)
        self._cfg, self._integ = self._rows

    def update(self, t: float, references: Mapping[str, float]) -> list[float]:
        """
        Advance every channel to ``(t, r[name])``; return the commands in order.

        ``references`` maps every channel name to its reference.  All samples
        are checked first, so a bad one changes no channel.
        """
        missing = [name for name in self._names if name not in references]
        if missing:
            raise ValueError(f'reference lacks channels {missing}')
        return self.update_array(t, [references[name] for name in self._names])

    def update_array(self, t: float, r: ArrayLike) -> list[float]:
        """
        Advance every channel to ``(t, r[k])``, references in channel order.

        Returns the commands as a list; checks as :meth:`update`.
        """
        t = float(t)
        r = np.asarray(r, dtype=float)
        if r.shape != (len(self._names),):
            raise ValueError(f'{r.size} references for {len(self._names)} channels')
        if not (math.isfinite(t) and np.isfinite(r).all()):
            bad = int(np.argmin(np.isfinite(r)))
            raise ValueError(f'reference for {self._names[bad]!r} must be finite, got '
                             f'{float(r[bad])!r} (t={t!r})')
        last = self._integ[:, INTEG_T]
        if not (np.isnan(last) | (t > last)).all():
            prev = float(np.nanmax(last))
            raise ValueError(f'sample time {t!r} is not after the previous {prev!r}')
        kernels.update(*self._arrays, self._cfg, self._integ, 0, len(self._names), t, r)
        return self._integ[:, INTEG_U].tolist()

    def run_loop(self, plants: 'PlantBank', t: ArrayLike, r: ArrayLike
                 ) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating]]:
        """
        Close the loop with ``plants`` (a :class:`~.plant.PlantBank`) over many samples.

        ``t`` (increasing sample times) and ``r`` (shape ``(samples, channels)``)
        are the references; each sample's commands drive the plants at once, as
        :meth:`update_array` then ``plants.step`` would.  Returns the arrays
        ``(u, y*, y)`` of shape ``(samples, channels)``.
        """
        t = np.ascontiguousarray(t, dtype=float)
        r = np.ascontiguousarray(r, dtype=float)
        if r.shape != (t.size, len(self._names)) or plants.names != self._names:
            raise ValueError('run_loop needs one reference per sample and channel and the '
                             'plants of the same channels')
        last = self._integ[:, INTEG_T]
        ordered = t.size == 0 or ((np.diff(t) > 0.0).all()
                                  and (np.isnan(last) | (t[0] > last)).all())
        if not (ordered and np.isfinite(t).all() and np.isfinite(r).all()):
            raise ValueError('run_loop needs finite references at increasing times')
        u, y_model, y = (np.empty_like(r) for _ in range(3))
        kernels.closed_loop(*self._arrays, self._cfg, self._integ, *plants.kernel_arrays(),
                            t, r, plants.noise(t.size), u, y_model, y)
        return u, y_model, y

    @property
    def commands(self) -> NDArray[np.floating]:
        """Every channel's command ``u``, in order (an array)."""
        return self._integ[:, INTEG_U].copy()

    @property
    def model_outputs(self) -> NDArray[np.floating]:
        """Every channel's model output ``y* = H[u]``, in order (an array)."""
        return self._integ[:, INTEG_Y].copy()

    @property
    def errors(self) -> NDArray[np.floating]:
        """Every channel's loop error ``e = r - y*``, in order (an array)."""
        return self._integ[:, INTEG_R] - self._integ[:, INTEG_Y]

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """Whether each channel's command sits at a limit, in order (a bool array)."""
        u = self._integ[:, INTEG_U]
        return (u <= self._cfg[:, CFG_U_LO]) | (u >= self._cfg[:, CFG_U_HI])

    def resync(self) -> None:
        """Hold every channel's command at the next sample (after a gap)."""
        self._integ[:, INTEG_T] = math.nan
