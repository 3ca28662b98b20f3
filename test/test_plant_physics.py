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
Physics of the stand against independent oracles (``docs/plant.md``).

Hand-computed orifice-flow balance, the closed-form hydraulic natural frequency, energy
bounds for the end stops and pressures, and a long random-command run for robustness.
"""

import math

import numpy as np
import pytest
from scipy import optimize

from servo_ident.plant import dac_output, dynamics, initial_state, PlantParams, rk4_run_fast
from servo_ident.plant import layout as L

P = PlantParams()


def _run(params, commands, x0):
    """Return the states at every sample instant for ``commands`` (one per sample)."""
    out = np.empty((len(commands) + 1, params.n_states))
    rk4_run_fast(np.array(x0, dtype=float), np.asarray(commands, dtype=float),
                 params.packed(), params.substep, params.substeps, out)
    return out


def _root(dp, dp_tr):
    """Return the smoothed square root of docs/plant.md eq. 2, written out for the oracle."""
    return dp / (dp ** 2 + dp_tr ** 2) ** 0.25


def _hand_balance(params, s):
    """
    Return the steady piston speed for a constant spool opening ``s`` (flow balance by hand).

    Unknowns v, p_A, p_B: flow in = piston displacement + leakage on each side, and the
    forces balance with friction at speed v.
    """
    a_a, a_b, kv, tr = params.area_a, params.area_b, params.kv, params.dp_tr
    p_s, p_t, c = params.supply_pressure, params.tank_pressure, params.leakage

    def friction(v):
        return ((params.friction_coulomb + (params.friction_static - params.friction_coulomb)
                 * math.exp(-(v / params.stribeck_velocity) ** 2))
                * math.tanh(v / params.friction_v_eps) + params.viscous_friction * v)

    def eqs(z):
        v, p_a, p_b = z[0], z[1] * 1e6, z[2] * 1e6
        if s >= 0:
            q_a, q_b = kv * s * _root(p_s - p_a, tr), -kv * s * _root(p_b - p_t, tr)
        else:
            q_a, q_b = kv * s * _root(p_a - p_t, tr), -kv * s * _root(p_s - p_b, tr)
        leak = c * (p_a - p_b)
        return [(q_a - a_a * v - leak) * 1e4, (q_b + a_b * v + leak) * 1e4,
                (p_a * a_a - p_b * a_b - friction(v) - params.load_force) * 1e-3]

    # guess from the plain square-root balance without friction and leakage
    v0 = math.copysign(0.4, s)
    sol = optimize.fsolve(eqs, [v0, p_s / 2e6, p_s / 2e6], xtol=1e-13, full_output=True)
    assert sol[2] == 1, sol[3]
    return sol[0][0]


@pytest.mark.parametrize('command, start', [(1.0, 0.01), (0.5, 0.01), (-1.0, 0.19)])
def test_steady_speed_matches_the_orifice_flow_balance(command, start):
    applied = dac_output(command, P.dac_bits)
    states = _run(P, np.full(300, applied), initial_state(P, start))
    v_sim = states[-1, L.V]
    v_hand = _hand_balance(P, applied)
    print(f'command {command:+.1f}: simulated {v_sim:.6f} m/s, flow balance {v_hand:.6f} m/s')
    assert abs(v_sim - v_hand) < 1e-4 * abs(v_hand)
    assert abs(states[-1, L.V] - states[-21, L.V]) < 1e-6 * abs(v_hand)  # settled
    if command == 1.0:
        assert v_hand == pytest.approx(0.4, abs=0.02)  # docs/plant.md: about 0.4 m/s with 500 N


def _numerical_jacobian(params, x, u):
    """Return df/dx of ``dynamics`` by central differences with per-state steps."""
    steps = np.array([1e-7, 1e-4, 1.0, 1.0, 1e-8, 1e-7])
    a = np.empty((x.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = steps[j]
        a[:, j] = (dynamics(0.0, x + e, u, params) - dynamics(0.0, x - e, u, params)) / (
            2 * steps[j])
    return a


@pytest.mark.parametrize('position', [0.1, 0.02, 0.18])
def test_hydraulic_natural_frequency_from_the_jacobian(position):
    # Coulomb/Stribeck friction off: tanh(v / v_eps) has slope F_S / v_eps = 3e5 N s/m at
    # rest, a regularisation artefact that would hide the hydraulic spring-mass mode
    params = P.replace(friction_coulomb=0.0, friction_static=0.0)
    x = initial_state(params, position)  # valve closed, p_A = p_B holding the load
    assert np.allclose(dynamics(0.0, x, 0.0, params), 0.0, atol=1e-6)
    a = _numerical_jacobian(params, x, 0.0)
    hydro = [L.P_A, L.P_B, L.X, L.V]
    eig = np.linalg.eigvals(a[np.ix_(hydro, hydro)])
    pair = eig[np.argmax(eig.imag)]
    v_a = params.dead_volume_a + params.area_a * position
    v_b = params.dead_volume_b + params.area_b * (params.stroke - position)
    w_h = math.sqrt(params.bulk_modulus / params.mass
                    * (params.area_a ** 2 / v_a + params.area_b ** 2 / v_b))
    zeta = -pair.real / abs(pair)
    print(f'x = {position} m: |lambda| / 2 pi = {abs(pair) / (2 * math.pi):.3f} Hz, '
          f'w_h / 2 pi = {w_h / (2 * math.pi):.3f} Hz, zeta = {zeta:.4f}')
    assert abs(abs(pair) - w_h) < 0.05 * w_h
    assert 0.0 < zeta < 0.05  # docs/plant.md: very light damping with the valve closed


def test_hydraulic_natural_frequency_from_a_load_step():
    # the nonlinear model rings at w_h after a load-force step with the valve closed
    params = P.replace(friction_coulomb=0.0, friction_static=0.0)
    x0 = initial_state(params)
    stepped = params.replace(load_force=params.load_force + 200.0)
    ts = params.sample_time
    n = 200
    out = np.empty((n * 10 + 1, params.n_states))
    fine = stepped.replace(sample_time=ts / 10, substeps=1)  # sample every RK4 step
    rk4_run_fast(x0.copy(), np.zeros(n * 10), fine.packed(), fine.substep, 1, out)
    v = out[:, L.V]
    crossings = np.flatnonzero((v[:-1] < 0) & (v[1:] >= 0))
    t_cross = (crossings + v[crossings] / (v[crossings] - v[crossings + 1])) * fine.sample_time
    period = np.mean(np.diff(t_cross))
    f_ring = 1.0 / period
    f_h = params.natural_frequency() / (2 * math.pi)
    print(f'ringing at {f_ring:.3f} Hz over {len(t_cross) - 1} periods, w_h / 2 pi = {f_h:.3f}')
    assert len(t_cross) > 5
    assert abs(f_ring - f_h) < 0.05 * f_h


def test_end_stops_hold_the_piston_in_the_stroke():
    commands = np.r_[np.ones(600), -np.ones(800)]
    states = _run(P, commands, initial_state(P))
    x, v = states[:, L.X], states[:, L.V]
    # penetration bound: the stop spring absorbs the impact energy and the largest pushing
    # force (full supply on the larger area, plus the load), damper and friction only help:
    # k d^2 / 2 = m v^2 / 2 + F d
    force = P.supply_pressure * max(P.area_a, P.area_b) + abs(P.load_force)
    k, m, v_max = P.endstop_stiffness, P.mass, float(np.max(np.abs(v)))
    depth = (force + math.sqrt(force ** 2 + k * m * v_max ** 2)) / k
    print(f'v_max {v_max:.3f} m/s, bound {depth * 1e3:.3f} mm, penetration '
          f'{-x.min() * 1e3:.3f} mm (retracted), {(x.max() - P.stroke) * 1e3:.3f} mm (extended)')
    assert -depth < x.min() < 0.0 and P.stroke < x.max() < P.stroke + depth
    # resting on a stop the spring carries the hydraulic force minus the load
    rest_out = states[600, L.X] - P.stroke
    assert rest_out == pytest.approx((states[600, L.P_A] * P.area_a - states[600, L.P_B]
                                      * P.area_b - P.load_force) / k, rel=1e-3)
    assert rest_out == pytest.approx((P.supply_pressure * P.area_a - P.load_force) / k, rel=0.01)
    assert states[-1, L.X] == pytest.approx(-(P.supply_pressure * P.area_b + P.load_force) / k,
                                            rel=0.01)


def _harsh_commands(rng, n):
    """Return full-scale random levels held 5-300 ms: reversals at full speed, stop hits."""
    segments, total = [], 0
    while total < n:
        length = int(rng.integers(5, 300))
        segments.append(np.full(length, rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)))
        total += length
    return np.concatenate(segments)[:n]


@pytest.mark.parametrize('kind', ['iid', 'harsh'])
def test_pressures_stay_physical_and_no_nan_under_random_commands(kind):
    rng = np.random.default_rng(21)
    n = 100_000
    commands = rng.uniform(-1.0, 1.0, n) if kind == 'iid' else _harsh_commands(rng, n)
    states = _run(P, dac_output(commands, P.dac_bits), initial_state(P))
    assert np.all(np.isfinite(states))
    p = states[:, [L.P_A, L.P_B]]
    # above p_S a chamber can only be pumped by the moving mass (the valve drives every
    # pressure towards p_S or p_T): the kinetic energy and the end-stop spring energy, stored
    # as fluid compression V dp^2 / (2 beta) in the smallest volume, bound dp; the load
    # adds at most its static pressure on the smaller area
    x = states[:, L.X]
    v_max = float(np.max(np.abs(states[:, L.V])))
    depth = max(-x.min(), x.max() - P.stroke, 0.0)
    energy = 0.5 * P.mass * v_max ** 2 + 0.5 * P.endstop_stiffness * depth ** 2
    margin = (math.sqrt(2.0 * P.bulk_modulus * energy / min(P.dead_volume_a, P.dead_volume_b))
              + abs(P.load_force) / min(P.area_a, P.area_b))
    print(f'{kind}: p in [{p.min():.0f}, {p.max():.0f}] Pa, margin {margin:.3g} Pa, '
          f'x in [{states[:, L.X].min():.5f}, {states[:, L.X].max():.5f}] m')
    assert p.min() >= P.pressure_floor
    assert p.max() <= P.supply_pressure + margin
    assert p.max() > P.supply_pressure * 0.9  # the run did load the chambers


def test_cavitation_floor_holds_when_the_mass_pulls_a_chamber():
    # extend at full speed, then close the valve: the moving mass expands chamber A with no
    # inflow, which would pull it below vacuum without the floor
    params = P.replace(pressure_floor=-5e4)
    states = _run(params, np.r_[np.ones(80), np.zeros(60)], initial_state(params, 0.01))
    p_a = states[:, L.P_A]
    assert p_a.min() == params.pressure_floor
    assert np.count_nonzero(p_a == params.pressure_floor) > 1  # it sat on the floor a while
    assert states[:, L.P_B].min() >= params.pressure_floor
    assert p_a[-1] > params.pressure_floor  # and recovers when the piston stops
