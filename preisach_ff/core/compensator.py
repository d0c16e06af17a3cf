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


The integrator is clamped to the command limits intersected with the model's
input range (beyond that range the model is saturated, so integrating further
would only wind up); tracking resumes as soon as the reference is reachable.
"""

import math

from .preisach import PreisachModel

__all__ = ['Compensator', 'CompensatorBank', 'InvalidSetting', 'METHODS', 'stable_step']

METHODS = ('explicit', 'implicit', 'inverse')


def stable_step(gain, slope):
    """Largest forward-Euler step ``h`` with ``K h A+ < 2`` (0 slope: unbounded)."""
    return math.inf if gain * slope == 0.0 else 2.0 / (gain * slope)


class InvalidSetting(ValueError):
    """
    A compensator setting out of range or unstable.

    ``setting`` names it (``gain``, ``method``, ``max_step``, ``command_limits``
    or ``initial_command``), so callers can point at the parameter.
    """

    def __init__(self, setting, message):
        super().__init__(message)
        self.setting = setting


def _finite(name, value):
    value = float(value)
    if not math.isfinite(value):
        raise InvalidSetting(name, f'{name} must be finite, got {value!r}')
    return value


class Compensator:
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

    def __init__(self, model, gain, method='explicit', max_step=1e-5, limits=None,
                 initial_command=0.0):
        if not isinstance(model, PreisachModel):
            raise TypeError('model must be a PreisachModel')
        self.model = model
        self._initial_memory = model.snapshot()
        self._scale = model.normalize()       # u = u_mid + u_half x, y = y_mid + y_half Y
        self._u = None
        self.configure(gain=gain, method=method, max_step=max_step,
                       limits=model.u_range if limits is None else limits)
        self._u0 = _finite('initial_command', initial_command)
        self.reset()

    # ------------------------------------------------------------------ configuration
    @property
    def gain(self):
        """Integral gain ``K``."""
        return self._gain

    @property
    def method(self):
        """Integration method name."""
        return self._method

    @property
    def max_step(self):
        """Largest explicit internal step ``h``."""
        return self._max_step

    @property
    def limits(self):
        """Command limits ``(u_min, u_max)`` as configured."""
        return self._limits

    def check(self, gain=None, method=None, max_step=None, limits=None):
        """
        Validate a configuration change without applying it.

        Returns the resulting ``(gain, method, max_step, limits)``; raises
        ``ValueError`` with the reason when it is out of range or, for the explicit
        method, unstable (``K h A+ >= 2``).
        """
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
        lo, hi = self.model.u_range
        if limits[1] <= lo or limits[0] >= hi:
            raise InvalidSetting('command_limits', f'command_limits {list(limits)} do not '
                                 f'overlap the model input range {[lo, hi]}')
        slope = self.model.max_slope()
        if method == 'explicit' and gain * max_step * slope >= 2.0:
            raise InvalidSetting('max_step', (
                f'explicit method unstable: K * h * max_slope = {gain:g} * {max_step:g} * '
                f'{slope:g} = {gain * max_step * slope:g} >= 2; the largest stable step '
                f'for K = {gain:g} is h < {stable_step(gain, slope):.6g} s '
                '(or use method implicit)'))
        return gain, method, max_step, limits

    def configure(self, gain=None, method=None, max_step=None, limits=None):
        """Apply a validated configuration change (see :meth:`check`)."""
        self._gain, self._method, self._max_step, self._limits = self.check(
            gain, method, max_step, limits)
        lo, hi = self.model.u_range
        self._lo, self._hi = max(self._limits[0], lo), min(self._limits[1], hi)
        u_mid, u_half = self._scale[:2]
        self._x_lo, self._x_hi = (self._lo - u_mid) / u_half, (self._hi - u_mid) / u_half
        if self._u is not None and not self._lo <= self._u <= self._hi:
            self._u = min(max(self._u, self._lo), self._hi)
            self._y = self.model.step(self._u)

    # ------------------------------------------------------------------ state
    @property
    def command(self):
        """Return the present command ``u``."""
        return self._u

    @property
    def model_output(self):
        """Return the model output ``y* = H[u]``."""
        return self._y

    @property
    def error(self):
        """Return the loop error ``e = r - y*`` at the last reference sample."""
        return self._r - self._y

    @property
    def time(self):
        """Time of the last reference sample, or None before the first."""
        return self._t

    @property
    def saturated(self):
        """Whether the command sits at a limit."""
        return self._u <= self._lo or self._u >= self._hi

    def reset(self):
        """Restore the initial model memory and the initial command ``u0``."""
        self.model.restore(self._initial_memory)
        self._u = min(max(self._u0, self._lo), self._hi)
        self._y = self.model.step(self._u)
        self._r = self._y
        self._t = None

    def resync(self):
        """Forget the last sample time: the next sample holds the command (a gap)."""
        self._t = None

    def snapshot(self):
        """Integrator and model memory as a plain JSON-serializable dict."""
        return {'u': self._u, 'y': self._y, 'r': self._r, 't': self._t,
                'model': self.model.snapshot()}

    def restore(self, state):
        """Restore a state taken by :meth:`snapshot`."""
        self.model.restore(state['model'])
        self._u, self._y, self._r = float(state['u']), float(state['y']), float(state['r'])
        self._t = None if state['t'] is None else float(state['t'])

    # ------------------------------------------------------------------ the loop
    def update(self, t, r):
        """
        Advance the loop to the reference sample ``(t, r)``; return the command ``u``.

        The first sample (and the first after :meth:`resync`) only sets the time
        base and holds the command.  Raises ``ValueError`` for a non-finite ``r`` or
        ``t``, or ``t`` not after the previous sample, and then changes nothing.
        """
        t, r = float(t), float(r)
        if not (math.isfinite(t) and math.isfinite(r)):
            raise ValueError(f'reference sample must be finite, got t={t!r}, r={r!r}')
        if self._t is not None and not t > self._t:
            raise ValueError(f'sample time {t!r} is not after the previous {self._t!r}')
        if self._t is not None:
            dt = t - self._t
            if self._method == 'explicit':
                self._explicit(dt, r)
            else:
                self._implicit(dt, r)
        self._t, self._r = t, r
        return self._u

    def _implicit(self, dt, r):
        """
        Backward Euler ``u + dt K H[u] = u_prev + dt K r`` (or ``H[u] = r``), exactly.

        Solved on the normalized plane by :meth:`PreisachModel.solve_normalized`.
        """
        u_mid, u_half, y_mid, y_half = self._scale
        if self._method == 'inverse':
            a, c, d = 0.0, 1.0, (r - y_mid) / y_half
        else:
            k = dt * self._gain
            a, c, d = 1.0, k * y_half / u_half, (self._u - u_mid + k * (r - y_mid)) / u_half
        x = self.model.solve_normalized(a, c, d, self._x_lo, self._x_hi)
        self._set(x, self.model.step_normalized(x))

    def _explicit(self, dt, r):
        """
        Forward Euler over ``dt`` in ``N = ceil(dt / max_step)`` equal steps.

        Runs on the normalized plane (``x``, ``Y``): ``x += g (R - Y)`` with
        ``g = h K y_half / u_half`` is ``u += h K (r - y*)`` in physical units.
        """
        u_mid, u_half, y_mid, y_half = self._scale
        n = max(1, math.ceil(dt / self._max_step - 1e-9))
        g = dt / n * self._gain * y_half / u_half
        r0 = (self._r - y_mid) / y_half
        dr = (r - self._r) / (n * y_half)
        x, y = (self._u - u_mid) / u_half, (self._y - y_mid) / y_half
        lo, hi = self._x_lo, self._x_hi
        step = self.model.step_normalized
        for m in range(1, n + 1):
            x += g * (r0 + m * dr - y)
            x = lo if x < lo else hi if x > hi else x
            y = step(x)
        self._set(x, y)

    def _set(self, x, y):
        """Take the normalized input and output; a command at a limit is the limit itself."""
        u_mid, u_half, y_mid, y_half = self._scale
        self._u = (self._lo if x == self._x_lo else self._hi if x == self._x_hi
                   else u_mid + u_half * x)
        self._y = y_mid + y_half * y


class CompensatorBank:
    """Independent compensator channels, each with its own model, gain and limits."""

    def __init__(self, channels):
        self.channels = dict(channels)
        if not self.channels:
            raise ValueError('a compensator bank needs at least one channel')

    @property
    def names(self):
        """Channel names in order."""
        return list(self.channels)

    def update(self, t, references):
        """
        Advance every channel to ``(t, r[name])``; return the commands in order.

        All samples are checked first, so a bad one changes no channel.
        """
        missing = [name for name in self.channels if name not in references]
        if missing:
            raise ValueError(f'reference lacks channels {missing}')
        values = {name: float(references[name]) for name in self.channels}
        for name, value in values.items():
            comp = self.channels[name]
            if not math.isfinite(value) or not math.isfinite(float(t)):
                raise ValueError(f'reference for {name!r} must be finite, got {value!r}')
            if comp.time is not None and not float(t) > comp.time:
                raise ValueError(f'sample time {t!r} is not after the previous {comp.time!r}')
        return [self.channels[name].update(t, values[name]) for name in self.channels]

    def reset(self):
        """Reset every channel."""
        for comp in self.channels.values():
            comp.reset()

    def resync(self):
        """Hold every channel's command at the next sample (after a gap)."""
        for comp in self.channels.values():
            comp.resync()
