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
The sampled test stand: the plant as the real-time target sees it (docs/plant.md, sampled).

Per sample ``k`` at ``t_k = k T_s``: the transducers are read (noise, 16-bit A/D), velocity
is the backward difference of the sampled position, then the command goes through the D/A
(saturation at +-10 V, quantisation) and is held over ``[t_k, t_k + T_s)`` while RK4
integrates the physics. A :class:`Measurement` is one row of the experiment: the readings
at ``t_k`` and the command applied from ``t_k`` on, which is the pairing the identifier
uses (``y_k`` does not yet depend on ``u_k``).

Typical closed loop::

    stand = TestStand(PlantParams(), seed=1)
    y = stand.measure()                 # sample 0, readings only
    for _ in range(1000):
        y = stand.step(controller(y))   # sample k with its applied command; then k + 1
"""

from dataclasses import dataclass, replace
import math
from typing import Any, Optional

import numpy as np

from servo_ident.plant import layout as L
from servo_ident.plant.dynamics import initial_state, rod_force, supply_pressure
from servo_ident.plant.integrator import rk4_sample, rk4_sample_fast
from servo_ident.plant.params import PlantParams
from servo_ident.plant.sensors import dac_output, Transducer


@dataclass(frozen=True)
class Measurement:
    """
    One sample of the stand: A/D readings at ``t`` and the command applied from ``t`` on.

    Attributes
    ----------
    k : int
        Sample index (0 at construction or reset).
    t : float
        Sample instant [s].
    position, velocity, force : float
        Piston position [m], backward-difference velocity [m/s] and rod (load) force [N] as
        the target reads them.
    pressure_a, pressure_b : float
        Chamber pressures [Pa] as the pressure transducers read them.
    true_position, true_velocity, true_force, true_supply : float
        The model's values at ``t`` (for tests and plots).
    applied_command : float or None
        Normalised D/A output held over ``[t, t + T_s)``; None from :meth:`TestStand.measure`
        before the sample's command is known.

    """

    k: int
    t: float
    position: float
    velocity: float
    force: float
    pressure_a: float
    pressure_b: float
    true_position: float
    true_velocity: float
    true_force: float
    true_supply: float
    applied_command: Optional[float] = None


class TestStand:
    """
    The simulated stand, one sample per :meth:`step` (zero-order-held command).

    Parameters
    ----------
    params : PlantParams, optional
        The stand (default: docs/plant.md's default set).
    seed : int
        Seed of the measurement-noise generator; the same seed and commands give the same
        run.
    x0 : array_like, optional
        Initial state (default: :func:`initial_state` at mid-stroke, at rest).
    fast : bool
        Use the numba-compiled RK4 kernel (default) or the plain-Python reference.

    """

    __test__ = False  # not a pytest test class, despite the name

    def __init__(self, params: Optional[PlantParams] = None, seed: int = 0,
                 x0: Optional[np.ndarray] = None, *, fast: bool = True) -> None:
        self._params = PlantParams() if params is None else params
        if not isinstance(self._params, PlantParams):
            raise ValueError(f'params must be a PlantParams, got {type(params).__name__}')
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f'seed must be a non-negative integer, got {seed!r}')
        self._seed = int(seed)
        self._x0 = None if x0 is None else self._checked_state(x0)
        self._sample = rk4_sample_fast if fast else rk4_sample
        self._configure()
        self.reset()

    # ----------------------------------------------------------------- state
    @property
    def params(self) -> PlantParams:
        """Return the parameters in force."""
        return self._params

    @property
    def state(self) -> np.ndarray:
        """Return a copy of the physical state ``[s, s_dot, p_A, p_B, x, v(, p_S)]``."""
        return self._x.copy()

    @property
    def t(self) -> float:
        """Return the current sample instant [s]."""
        return self._t_base + (self._k - self._k_base) * self._params.sample_time

    @property
    def k(self) -> int:
        """Return the current sample index."""
        return self._k

    def reset(self, x0: Optional[np.ndarray] = None) -> None:
        """Return to the initial state (or ``x0``), ``t = 0`` and the seeded noise sequence."""
        if x0 is not None:
            self._x0 = self._checked_state(x0)
        self._x = (initial_state(self._params) if self._x0 is None else self._x0).copy()
        self._rng = np.random.default_rng(self._seed)
        self._k = self._k_base = 0
        self._t_base = 0.0
        self._pending: Optional[Measurement] = None
        self._last_position: Optional[float] = None

    def set_params(self, **changes: Any) -> PlantParams:
        """
        Change parameters at run time without touching the physical state; return the new set.

        Load mass, load force, supply pressure (a setpoint step with the regulated supply)
        and any other field may change; the state vector carries over unchanged, so
        positions, velocities and pressures are continuous. Switching the regulated supply
        on adds the supply state at the pressure in force; switching it off drops it.
        Invalid values raise ``ValueError`` and leave the stand as it was.
        """
        new = self._params.replace(**changes)
        old = self._params
        if new.regulated_supply and not old.regulated_supply:
            self._x = np.append(self._x, old.supply_pressure)
        elif old.regulated_supply and not new.regulated_supply:
            self._x = self._x[:L.N_STATES].copy()
        if new.sample_time != old.sample_time:
            self._t_base, self._k_base = self.t, self._k
        if self._x0 is not None and self._x0.shape != (new.n_states,):
            self._x0 = None
        self._params = new
        self._configure()
        return new

    # ----------------------------------------------------------------- sampling
    def measure(self) -> Measurement:
        """
        Return the readings of the current sample (noise drawn once per sample).

        ``applied_command`` is None: the sample's command is not known yet.
        """
        if self._pending is None:
            self._pending = self._read()
        return self._pending

    def step(self, command: float) -> Measurement:
        """
        Apply ``command`` (normalised, -1..1 = +-10 V) over one sample and advance.

        Returns the :class:`Measurement` of the sample just completed: readings at its start
        and ``applied_command``, the D/A output actually held (saturated, quantised). A
        non-finite command raises ``ValueError`` (the stand keeps its state).
        """
        command = float(command)
        if not math.isfinite(command):
            raise ValueError(f'command must be finite, got {command!r}')
        meas = self.measure()
        applied = dac_output(command, self._params.dac_bits)
        self._sample(self._x, applied, self._packed, self._params.substep,
                     self._params.substeps)
        self._k += 1
        self._pending = None
        return replace(meas, applied_command=applied)

    # ----------------------------------------------------------------- internals
    def _configure(self) -> None:
        """Build the packed parameter vector and the transducers from the parameters."""
        p = self._params
        self._packed = p.packed()
        self._position = Transducer(p.position_range, p.position_noise, p.adc_bits)
        self._force = Transducer(p.force_range, p.force_noise, p.adc_bits)
        self._pressure = Transducer(p.pressure_range, p.pressure_noise, p.adc_bits)

    def _checked_state(self, x0) -> np.ndarray:
        """Return ``x0`` as a float array after checking its shape and finiteness."""
        x = np.array(x0, dtype=float)
        if x.shape != (self._params.n_states,):
            raise ValueError(f'x0 must have shape ({self._params.n_states},), got {x.shape}')
        if not np.all(np.isfinite(x)):
            raise ValueError('x0 must be finite')
        return x

    def _read(self) -> Measurement:
        """Read the transducers at the current state (noise in a fixed order)."""
        x = self._x
        z = self._rng.standard_normal(4)
        pos = float(x[L.X])
        force = float(rod_force(x, self._packed))
        position = self._position.convert(pos + self._position.sigma * z[0])
        velocity = (0.0 if self._last_position is None
                    else (position - self._last_position) / self._params.sample_time)
        self._last_position = position
        return Measurement(
            k=self._k, t=self.t, position=position, velocity=velocity,
            force=self._force.convert(force + self._force.sigma * z[1]),
            pressure_a=self._pressure.convert(float(x[L.P_A]) + self._pressure.sigma * z[2]),
            pressure_b=self._pressure.convert(float(x[L.P_B]) + self._pressure.sigma * z[3]),
            true_position=pos, true_velocity=float(x[L.V]), true_force=force,
            true_supply=float(supply_pressure(x, self._packed)))
