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
The assembled right-hand side of the valve-cylinder model (docs/plant.md "States and equations").

:func:`state_derivative` is the kernel (plain Python, compiled by numba inside the
integrator); :func:`dynamics` wraps it in python-control's ``updfcn(t, x, u, params)`` shape
for oracles such as ``scipy.integrate.solve_ivp`` and for linearisation, running the
compiled kernel; :func:`dynamics_reference` runs the very same equations interpreted.
"""

from typing import Optional

import numpy as np

from servo_ident.plant import layout as L
from servo_ident.plant.chambers import chamber_volumes, net_flows, pressure_rate
from servo_ident.plant.endstops import endstop_force
from servo_ident.plant.friction import friction_force
from servo_ident.plant.jit import compile_kernel, kernel
from servo_ident.plant.orifice import metering_flows
from servo_ident.plant.params import PlantParams
from servo_ident.plant.supply import supply_rate
from servo_ident.plant.valve import metering_opening, spool_rates


@kernel
def supply_pressure(x, p) -> float:
    """Return the supply pressure: the state ``x[P_S]`` if regulated, else the parameter."""
    if p[L.K_SUPPLY_TAU] > 0.0:
        return x[L.P_S]
    return p[L.K_SUPPLY]


@kernel
def rod_force(x, p) -> float:
    """
    Return the force the rod passes to the load [N]: what the force transducer reads.

    ``p_A A_A - p_B A_B - F_f(v) - F_es(x, v)`` (friction and end stops act in the
    cylinder), so that ``m v' = rod_force - F_ext`` (docs/plant.md eq. 4); at rest it equals the
    load force.
    """
    v = x[L.V]
    return (x[L.P_A] * p[L.K_AREA_A] - x[L.P_B] * p[L.K_AREA_B]
            - friction_force(v, p[L.K_FC], p[L.K_FS], p[L.K_VS], p[L.K_B], p[L.K_VEPS])
            - endstop_force(x[L.X], v, p[L.K_STROKE], p[L.K_KES], p[L.K_CES]))


@kernel
def state_derivative(x, u, p, dx) -> None:
    """
    Write ``dx/dt`` into ``dx`` for state ``x``, normalised valve command ``u``, packed ``p``.

    Implements docs/plant.md eqs. 1-5 in order: spool, metering edges, chambers (with leakage and
    the cavitation floor), piston (friction, load, end stops), regulated supply.
    """
    s_rate, s_acc = spool_rates(x[L.S], x[L.S_DOT], u, p[L.K_ORDER], p[L.K_WN], p[L.K_ZETA],
                                p[L.K_TAU])
    dx[L.S] = s_rate
    dx[L.S_DOT] = s_acc

    p_s = supply_pressure(x, p)
    p_a = x[L.P_A]
    p_b = x[L.P_B]
    opening = metering_opening(x[L.S], p[L.K_OVERLAP])
    q_a, q_b = metering_flows(opening, p_a, p_b, p_s, p[L.K_TANK], p[L.K_KV], p[L.K_DP_TR])
    v_a, v_b = chamber_volumes(x[L.X], p[L.K_AREA_A], p[L.K_AREA_B], p[L.K_STROKE],
                               p[L.K_VOL_A0], p[L.K_VOL_B0])
    n_a, n_b = net_flows(q_a, q_b, p_a, p_b, x[L.V], p[L.K_AREA_A], p[L.K_AREA_B],
                         p[L.K_LEAK])
    dx[L.P_A] = pressure_rate(p_a, n_a, v_a, p[L.K_BETA], p[L.K_FLOOR])
    dx[L.P_B] = pressure_rate(p_b, n_b, v_b, p[L.K_BETA], p[L.K_FLOOR])

    dx[L.X] = x[L.V]
    dx[L.V] = (rod_force(x, p) - p[L.K_LOAD]) / p[L.K_MASS]

    if p[L.K_SUPPLY_TAU] > 0.0:
        dx[L.P_S] = supply_rate(x[L.P_S], p[L.K_SUPPLY], p[L.K_SUPPLY_TAU])


@kernel
def derivative(x, u, p):
    """Return ``dx/dt`` as a new array (:func:`state_derivative` without an output argument)."""
    dx = np.zeros(x.shape[0])
    state_derivative(x, u, p, dx)
    return dx


derivative_fast = compile_kernel(derivative)


def dynamics(t: float, x: np.ndarray, u, params: PlantParams) -> np.ndarray:
    """
    Return ``dx/dt`` in python-control's ``updfcn(t, x, u, params)`` shape.

    Runs the compiled kernel (numba); :func:`dynamics_reference` is the interpreted one.

    Parameters
    ----------
    t : float
        Time [s] (the model is time invariant; kept for the signature).
    x : array_like, shape (6,) or (7,)
        State ``[s, s_dot, p_A, p_B, x, v]`` (+ ``p_S`` with a regulated supply).
    u : float or array_like of one element
        Normalised valve command applied to the spool (after D/A), -1..1.
    params : PlantParams
        The stand.

    Returns
    -------
    ndarray
        The state derivative, same shape as ``x``.

    """
    return derivative_fast(*_arguments(x, u, params))


def dynamics_reference(t: float, x: np.ndarray, u, params: PlantParams) -> np.ndarray:
    """Return ``dx/dt`` like :func:`dynamics`, with the equations run as plain Python."""
    return derivative(*_arguments(x, u, params))


def _arguments(x, u, params: PlantParams):
    """Return the kernel arguments (state, command, packed parameters), checked."""
    x = np.asarray(x, dtype=float)
    if x.shape != (params.n_states,):
        raise ValueError(f'state must have shape ({params.n_states},), got {x.shape}')
    if not isinstance(u, float):
        u = float(np.asarray(u, dtype=float).reshape(-1)[0])
    return x, u, params.packed()


def equilibrium_pressure(params: PlantParams) -> float:
    """
    Return the chamber pressure p with ``p_A = p_B = p`` that holds the load at rest.

    With the valve centred and equal pressures nothing flows (no leakage) and the piston is
    at rest when ``p (A_A - A_B) = F_ext``; the value is clipped to the cavitation floor.
    """
    return max(params.load_force / (params.area_a - params.area_b), params.pressure_floor)


def initial_state(params: PlantParams, position: Optional[float] = None) -> np.ndarray:
    """
    Return a resting state at ``position`` (default mid-stroke): spool centred, piston at rest.

    Chamber pressures are :func:`equilibrium_pressure`, so the state is an equilibrium unless
    the load force needs a pressure below the floor; a regulated supply starts at its
    setpoint.
    """
    pos = params.stroke / 2.0 if position is None else float(position)
    if not 0.0 <= pos <= params.stroke:
        raise ValueError(f'initial position {pos:g} m is outside the stroke '
                         f'[0, {params.stroke:g}]')
    x = np.zeros(params.n_states)
    x[L.P_A] = x[L.P_B] = equilibrium_pressure(params)
    x[L.X] = pos
    if params.regulated_supply:
        x[L.P_S] = params.supply_pressure
    return x
