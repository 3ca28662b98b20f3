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
Small-signal model of the stand around a resting operating point.

The valve-voltage-to-position path is an integrator plus the hydraulic resonance (plus the
spool): the structure behind the paper's finding that ARX order 3 is adequate (docs/plant.md,
"What it implies"). :func:`linearise` returns it as continuous state-space matrices from
central differences of :func:`~servo_ident.plant.dynamics.dynamics`.

Coulomb and Stribeck friction are left out by default: ``tanh(v / v_eps)`` has slope
``F_S / v_eps`` at rest (3e5 N s/m with the defaults), an artefact of the regularisation
width that would turn a small-signal model into a stuck piston. Pass ``coulomb=True`` to
keep it.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from servo_ident.plant import layout as L
from servo_ident.plant.dynamics import dynamics
from servo_ident.plant.orifice import smoothed_root
from servo_ident.plant.params import PlantParams


@dataclass(frozen=True)
class LinearModel:
    """
    ``dx/dt = a dx + b du``, ``dy = c dx + d du`` around ``(x_op, u_op)``; y = piston position.

    Deviations ``dx = x - x_op``, ``du = u - u_op`` (normalised command).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    x_op: np.ndarray
    u_op: float

    def poles(self) -> np.ndarray:
        """Return the eigenvalues of ``a`` [1/s]."""
        return np.linalg.eigvals(self.a)

    def discretise(self, ts: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the zero-order-hold equivalent ``(ad, bd, cd, dd)`` at sample time ``ts``."""
        if not ts > 0.0:
            raise ValueError(f'sample time must be positive, got {ts!r}')
        from scipy import signal  # imported here: scipy.signal costs ~1 s at start-up
        ad, bd, cd, dd, _ = signal.cont2discrete((self.a, self.b, self.c, self.d), ts,
                                                 method='zoh')
        return ad, bd, cd, dd


def state_scales(params: PlantParams) -> np.ndarray:
    """Return a typical magnitude per state (finite-difference steps, solver scaling)."""
    scales = np.array([1.0, params.spool_wn, params.supply_pressure, params.supply_pressure,
                       params.stroke, 0.1, params.supply_pressure])
    return scales[:params.n_states]


def jacobian(params: PlantParams, x: np.ndarray, u: float,
             rel_step: float = 1e-6) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return ``(df/dx, df/du)`` of :func:`dynamics` at ``(x, u)`` by central differences.

    Steps are ``rel_step`` times :func:`state_scales` (and ``rel_step`` for ``u``).
    """
    x = np.asarray(x, dtype=float)
    steps = rel_step * state_scales(params)
    n = x.size
    a = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = steps[j]
        a[:, j] = (dynamics(0.0, x + e, u, params) - dynamics(0.0, x - e, u, params)) / (
            2.0 * steps[j])
    b = ((dynamics(0.0, x, u + rel_step, params) - dynamics(0.0, x, u - rel_step, params))
         / (2.0 * rel_step)).reshape(n, 1)
    return a, b


def operating_point(params: PlantParams,
                    position: Optional[float] = None) -> Tuple[np.ndarray, float]:
    """
    Return a resting equilibrium ``(x_op, u_op)`` at ``position`` (default mid-stroke).

    At rest the valve must feed exactly the piston leakage, so ``Q_A = -Q_B = C_Li (p_A -
    p_B)``; with both metering edges of one side open this means equal drops across them,
    ``p_A + p_B = p_S + p_T`` (the symmetric operating point of a critically lapped valve),
    and ``p_A A_A - p_B A_B = F_ext``. The small spool offset ``u_op`` that carries the
    leakage is solved for; without leakage it is 0.
    """
    x = params.stroke / 2.0 if position is None else float(position)
    p_s, p_t = params.supply_pressure, params.tank_pressure
    a_a, a_b = params.area_a, params.area_b
    p_a = (params.load_force + (p_s + p_t) * a_b) / (a_a + a_b)
    p_b = p_s + p_t - p_a
    u = 0.0
    if params.leakage > 0.0:
        leak = params.leakage * (p_a - p_b)
        u = leak / (params.kv * smoothed_root(p_s - p_a if leak > 0 else p_a - p_t,
                                              params.dp_tr))
    x_op = np.zeros(params.n_states)
    x_op[L.X] = x
    if params.regulated_supply:
        x_op[L.P_S] = p_s
    if params.leakage == 0.0:
        x_op[L.S], x_op[L.P_A], x_op[L.P_B] = u, p_a, p_b
        return x_op, u

    from scipy import optimize  # imported here, like scipy.signal above
    scale = np.array([max(abs(u), 1e-6), p_s, p_s])

    def residual(z: np.ndarray) -> np.ndarray:
        trial = x_op.copy()
        trial[L.S], trial[L.P_A], trial[L.P_B] = z * scale
        dx = dynamics(0.0, trial, trial[L.S], params)
        return np.array([dx[L.P_A], dx[L.P_B], dx[L.V] * params.mass / (p_s * a_a)
                         * params.bulk_modulus])

    sol = optimize.root(residual, np.array([u, p_a, p_b]) / scale, method='hybr',
                        options={'xtol': 1e-13})
    if not sol.success:
        raise ValueError(f'no resting operating point found at x = {x:g} m: {sol.message}')
    x_op[L.S], x_op[L.P_A], x_op[L.P_B] = sol.x * scale
    return x_op, float(x_op[L.S])


def linearise(params: PlantParams, position: Optional[float] = None,
              coulomb: bool = False) -> LinearModel:
    """
    Return the small-signal :class:`LinearModel` from valve command to piston position.

    Parameters
    ----------
    params : PlantParams
        The stand.
    position : float, optional
        Piston position of the operating point [m] (default mid-stroke).
    coulomb : bool
        Keep the Coulomb/Stribeck friction in the Jacobian (see the module docstring).

    """
    if not coulomb:
        params = params.replace(friction_coulomb=0.0, friction_static=0.0)
    x_op, u_op = operating_point(params, position)
    a, b = jacobian(params, x_op, u_op)
    c = np.zeros((1, params.n_states))
    c[0, L.X] = 1.0
    return LinearModel(a=a, b=b, c=c, d=np.zeros((1, 1)), x_op=x_op, u_op=u_op)
