# Copyright 2026 servo_ident developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
PID executors: the positional form and the incremental (velocity) form (docs/tuning.md, PID forms).

:class:`PositionalPid` is the executor users expect from ros2_control's control_toolbox:
output clamp, integral clamp, anti-windup by back-calculation or conditional integration,
derivative on measurement through a first-order filter, and gain changes that do not make the
output jump because the integral is stored as the sum of ``ki e T0``.

:class:`IncrementalPid` runs any design ``(1 - z^-1) R~ u = Q e`` exactly, in particular the
pole-placement PID ``du(k) = -gamma du(k-1) + q0 e(k) + q1 e(k-1) + q2 e(k-2)``. It keeps the
history of the *applied* (clamped) output and its increments, which is the anti-windup of the
velocity form, and a change of coefficients leaves that history alone (bumpless).

Both read ``step(reference, measurement)`` with the error ``e = reference - measurement``
and expose the last step as a :class:`PidState`.
"""

import math
from typing import NamedTuple, Optional, Sequence

import numpy as np

from servo_ident.control.design import Design
from servo_ident.control.pid_forms import delta_from_q, q_from_parallel
from servo_ident.estimation.base import check_choice, check_float

ANTI_WINDUP = ('back_calculation', 'conditional', 'none')
DERIVATIVE_ON = ('measurement', 'error')
GAIN_TRANSFER = ('integral', 'output')


class PidState(NamedTuple):
    """
    The terms of the last step.

    For :class:`PositionalPid` ``p + i + d = u_raw``. For :class:`IncrementalPid` the
    terms are those of the increment, ``p + i + d + extra = u_raw - u(k-1)``:
    ``i = ki T0 e(k)``, ``p = kp (e(k) - e(k-1))``, ``d = (kd/T0)`` times the second
    difference of ``e``, and ``extra`` the rest (``-gamma du(k-1)``, higher differences).
    """

    p: float
    i: float
    d: float
    extra: float
    u: float
    """Applied output, after the clamp."""
    u_raw: float
    """Output before the clamp."""
    saturated: bool
    """True when the clamp acted."""
    error: float


def _check_limits(low, high, low_name: str, high_name: str):
    low = check_float(low_name, low, low_open=False) if low is not None else -math.inf
    high = check_float(high_name, high, low_open=False) if high is not None else math.inf
    if not low < high:
        raise ValueError(f'{low_name} must be < {high_name}, got {low} >= {high}')
    return low, high


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def _finite(name: str, value) -> float:
    return check_float(name, value)


class PositionalPid:
    """
    Positional PID ``u = kp e + I + D`` with clamps, anti-windup and a filtered derivative.

    Per step, with ``e = r - y`` and ``x = -y`` (``derivative_on='measurement'``) or ``x = e``:

    - ``f(k) = a f(k-1) + (x(k) - x(k-1)) / (T_f + T0)``, ``a = T_f / (T_f + T0)``: the
      backward-Euler form of ``s / (T_f s + 1)`` (``T_f = 0``: the backward difference of
      docs/tuning.md); ``D = kd f``. The first step takes ``x(k-1) = x(k)`` (no kick).
    - ``I' = clip(I(k-1) + ki T0 e(k), i_min, i_max)`` (backward rectangle, stored as the sum
      of ``ki e T0``), ``v = kp e + I' + D``, ``u = clip(v, u_min, u_max)``.
    - anti-windup ``'conditional'``: when the clamp acts and the integral increment pushes
      further into it (``ki e (v - u) > 0``) the integral is not updated,
      ``I(k) = I(k-1)``, and ``v``, ``u`` are formed again with it;
      ``'back_calculation'``: ``I(k) = clip(I' + (T0/T_t)(u - v), i_min, i_max)``;
      ``'none'``: ``I(k) = I'``.

    Without clamps, with ``derivative_on='error'`` and ``T_f = 0`` this is exactly the
    velocity form ``du = q0 e(k) + q1 e(k-1) + q2 e(k-2)`` of the same gains.

    Parameters
    ----------
    kp, ki, kd : float
        Parallel gains (``ki = K_P/T_I``, ``kd = K_P T_D``).
    T0 : float
        Sample time [s].
    u_min, u_max : float
        Output clamp (the valve limits, normalised: -1..1).
    i_min, i_max : float or None
        Integral clamp; None takes the output limits.
    anti_windup : str
        ``'back_calculation'`` (default), ``'conditional'`` or ``'none'``.
    tracking_time : float or None
        ``T_t`` of back-calculation; None: ``sqrt(T_I T_D)`` for a PID, ``T_I`` for a PI
        (Astrom and Hagglund), never below ``T0``.
    derivative_on : str
        ``'measurement'`` (default: no derivative kick on reference steps) or ``'error'``.
    filter_time : float
        ``T_f`` >= 0 [s] of the derivative filter.

    """

    def __init__(self, kp: float, ki: float, kd: float, *, T0: float,
                 u_min: float = -1.0, u_max: float = 1.0,
                 i_min: Optional[float] = None, i_max: Optional[float] = None,
                 anti_windup: str = 'back_calculation', tracking_time: Optional[float] = None,
                 derivative_on: str = 'measurement', filter_time: float = 0.0) -> None:
        self.T0 = check_float('T0', T0, low=0.0)
        self.u_min, self.u_max = _check_limits(u_min, u_max, 'u_min', 'u_max')
        self.i_min, self.i_max = _check_limits(self.u_min if i_min is None else i_min,
                                               self.u_max if i_max is None else i_max,
                                               'i_min', 'i_max')
        self.anti_windup = check_choice('anti_windup', anti_windup, ANTI_WINDUP)
        self.derivative_on = check_choice('derivative_on', derivative_on, DERIVATIVE_ON)
        self._tracking = (None if tracking_time is None
                          else check_float('tracking_time', tracking_time, low=0.0))
        self.filter_time = check_float('filter_time', filter_time, low=0.0, low_open=False)
        self._alpha = self.filter_time / (self.filter_time + self.T0)
        self._beta = 1.0 / (self.filter_time + self.T0)
        self.kp = self.ki = self.kd = 0.0
        self._set(kp, ki, kd)
        self.reset()

    def _set(self, kp, ki, kd) -> None:
        self.kp, self.ki, self.kd = _finite('kp', kp), _finite('ki', ki), _finite('kd', kd)

    @property
    def tracking_time(self) -> float:
        """Return ``T_t`` of back-calculation for the present gains."""
        if self._tracking is not None:
            return self._tracking
        if self.ki == 0.0 or self.kp == 0.0 or self.kp / self.ki <= 0.0:
            return self.T0
        T_I = self.kp / self.ki
        T_D = self.kd / self.kp
        return max(math.sqrt(T_I * T_D) if T_D > 0.0 else T_I, self.T0)

    def reset(self, u: float = 0.0) -> None:
        """Start again with the integral at ``u`` (output ``u`` at zero error)."""
        self.integral = _clip(_finite('u', u), self.i_min, self.i_max)
        self._f = 0.0
        self._x_prev = None
        self._e = 0.0
        self._state = PidState(0.0, self.integral, 0.0, 0.0, self.integral, self.integral,
                               False, 0.0)

    def set_gains(self, kp: float, ki: float, kd: float, *, transfer: str = 'integral') -> None:
        """
        Change the gains without a jump of the output.

        ``transfer='integral'`` (default): nothing else changes; because the integral is the
        stored sum of ``ki e T0`` a new ``ki`` acts on future errors only. ``'output'``
        also moves the change of the P and D terms into the integral,
        ``I += (kp_old - kp) e + (kd_old - kd) f``, so that the next output equals the last
        one when the error and its derivative have not changed (bumpless transfer).
        """
        check_choice('transfer', transfer, GAIN_TRANSFER)
        old = (self.kp, self.kd)
        self._set(kp, ki, kd)
        if transfer == 'output':
            shift = (old[0] - self.kp) * self._e + (old[1] - self.kd) * self._f
            self.integral = _clip(self.integral + shift, self.i_min, self.i_max)

    @property
    def state(self) -> PidState:
        """Return the terms of the last step."""
        return self._state

    def step(self, reference: float, measurement: float) -> float:
        """Return the clamped output for this sample (see the class docstring)."""
        e = reference - measurement
        x = -measurement if self.derivative_on == 'measurement' else e
        x_prev = x if self._x_prev is None else self._x_prev
        f = self._alpha * self._f + (x - x_prev) * self._beta
        p = self.kp * e
        d = self.kd * f
        i_prev = self.integral
        i = _clip(i_prev + self.ki * self.T0 * e, self.i_min, self.i_max)
        v = p + i + d
        u = _clip(v, self.u_min, self.u_max)
        i_next = i
        if u != v:
            if self.anti_windup == 'conditional':
                if self.ki * e * (v - u) > 0.0:
                    i = i_next = i_prev
                    v = p + i + d
                    u = _clip(v, self.u_min, self.u_max)
            elif self.anti_windup == 'back_calculation':
                i_next = _clip(i + self.T0 / self.tracking_time * (u - v),
                               self.i_min, self.i_max)
        self.integral = i_next
        self._f = f
        self._x_prev = x
        self._e = e
        self._state = PidState(p, i, d, 0.0, u, v, u != v, e)
        return u


class IncrementalPid:
    """
    Exact executor of ``(1 - z^-1) R~(z^-1) u = Q(z^-1) e`` in the velocity form.

    ``du(k) = -r1 du(k-1) - .. + q0 e(k) + q1 e(k-1) + ..``; for the pole-placement PID
    ``R~ = 1 + gamma z^-1`` (docs/tuning.md). The output ``u(k) = clip(u(k-1) + du(k))`` and the
    stored history are those of the applied output: ``du(k)`` is kept as ``u(k) - u(k-1)``
    after the clamp, so the controller does not wind up while the valve is saturated.

    It acts on the error only, as the design's closed loop assumes: a reference step reaches
    the output through all of ``Q`` (derivative kick included); use :class:`PositionalPid`
    for derivative on measurement and a derivative filter.

    Parameters
    ----------
    q : sequence of float
        ``(q0, q1, ..)``.
    r : sequence of float
        Monic ``R~ = (1, r1, ..)``; ``(1.0,)`` for a PID, ``(1.0, gamma)`` for the
        pole-placement PID.
    u_min, u_max : float
        Output clamp.
    u0 : float
        Output before the first step (bumpless start from the present command).

    """

    def __init__(self, q: Sequence[float], r: Sequence[float] = (1.0,), *,
                 u_min: float = -1.0, u_max: float = 1.0, u0: float = 0.0) -> None:
        self.u_min, self.u_max = _check_limits(u_min, u_max, 'u_min', 'u_max')
        self._e = []
        self._du = []
        self.q = self.r = ()
        self.set_controller(q, r)
        self.reset(u0)

    @classmethod
    def from_design(cls, design: Design, **kwargs) -> 'IncrementalPid':
        """Return an executor of ``design`` (``kwargs``: ``u_min``, ``u_max``, ``u0``)."""
        return cls(design.q, design.r, **kwargs)

    @classmethod
    def from_gains(cls, kp: float, ki: float, kd: float, T0: float,
                   **kwargs) -> 'IncrementalPid':
        """Return the velocity-form PID of the parallel gains."""
        return cls(q_from_parallel(kp, ki, kd, T0), (1.0,), **kwargs)

    def set_controller(self, q: Sequence[float], r: Sequence[float] = (1.0,)) -> None:
        """
        Replace the coefficients; the error and increment history stay (bumpless).

        A longer ``Q`` or ``R~`` than kept so far sees zeros for the samples it never saw.
        """
        q = tuple(float(v) for v in q)
        r = tuple(float(v) for v in r)
        if not q or not all(math.isfinite(v) for v in q):
            raise ValueError(f'q must be one or more finite numbers, got {q!r}')
        if not r or r[0] != 1.0 or not all(math.isfinite(v) for v in r):
            raise ValueError(f'r must be finite and monic (r[0] == 1), got {r!r}')
        self.q, self.r = q, r
        self._delta = delta_from_q(q)
        self._e.extend([0.0] * (len(q) - 1 - len(self._e)))
        self._du.extend([0.0] * (len(r) - 1 - len(self._du)))

    def set_design(self, design: Design) -> None:
        """Run ``design`` from the next step on (bumpless)."""
        self.set_controller(design.q, design.r)

    def reset(self, u0: float = 0.0) -> None:
        """Clear the history; the output before the next step is ``u0``."""
        self.u = _clip(_finite('u0', u0), self.u_min, self.u_max)
        self._e[:] = [0.0] * len(self._e)
        self._du[:] = [0.0] * len(self._du)
        self._last = None

    def step(self, reference: float, measurement: float) -> float:
        """Return the clamped output for this sample."""
        e = reference - measurement
        q = self.q
        du = q[0] * e
        past_e = self._e
        for j in range(1, len(q)):
            du += q[j] * past_e[j - 1]
        r = self.r
        past_du = self._du
        filt = 0.0
        for i in range(1, len(r)):
            filt -= r[i] * past_du[i - 1]
        du += filt
        u_prev = self.u
        u_raw = u_prev + du
        u = _clip(u_raw, self.u_min, self.u_max)
        self._last = (e, tuple(past_e[:len(q) - 1]), filt, u, u_raw)
        if past_e:
            past_e.insert(0, e)
            past_e.pop()
        if past_du:
            past_du.insert(0, u - u_prev)
            past_du.pop()
        self.u = u
        return u

    @property
    def state(self) -> PidState:
        """Return the terms of the last increment (computed on request)."""
        if self._last is None:
            return PidState(0.0, 0.0, 0.0, 0.0, self.u, self.u, False, 0.0)
        e, past, filt, u, u_raw = self._last
        window = np.array((e,) + past)
        # backward differences delta^i e(k), i = 0..len(q)-1, from the error window
        diffs = np.empty(window.size)
        w = window
        for i in range(window.size):
            diffs[i] = w[0]
            w = w[:-1] - w[1:]
        terms = self._delta * diffs
        rest = float(terms[3:].sum()) + filt
        padded = np.concatenate([terms, np.zeros(max(0, 3 - terms.size))])
        return PidState(float(padded[1]), float(padded[0]), float(padded[2]), rest, u, u_raw,
                        u != u_raw, e)
