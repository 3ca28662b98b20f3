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
The test stand's parameters: one typed, validated, immutable object in SI units.

Defaults are the self-consistent laboratory stand of docs/plant.md ("Default parameter set").
Every field carries its unit, an inclusive valid range and a one-line description in the
dataclass field metadata (:func:`describe`), which the plant node turns into ROS parameter
descriptors, so the range and the words live in one place.
"""

from dataclasses import dataclass, field, fields, replace as dc_replace
import math
from typing import Any, Dict, Optional, Tuple

import numpy as np

from servo_ident.plant import layout

#: Full scale of the converters and the command: +-10 V is command +-1 (docs/plant.md).
FULL_SCALE_VOLTS = 10.0
#: Classic RK4 is stable for real eigenvalues with |lambda h| < 2.785; keep a margin.
RK4_LIMIT = 2.5


def _param(default: Any, unit: str, low: Optional[float], high: Optional[float],
           doc: str) -> Any:
    """Return a dataclass field with its unit, valid range and description as metadata."""
    return field(default=default, metadata={'unit': unit, 'low': low, 'high': high, 'doc': doc})


@dataclass(frozen=True)
class PlantParams:
    """
    Parameters of the valve-controlled cylinder with mass load (docs/plant.md), SI units.

    Construct with keyword arguments; every value is checked against its range and the
    combinations are checked too (rod narrower than the bore, supply above tank, RK4
    substep short enough for the stiffest mode...). A refused value raises ``ValueError``
    naming the parameter and the reason. :meth:`replace` returns a new validated object.

    Examples
    --------
    >>> p = PlantParams(mass=150.0)
    >>> round(p.area_a * 1e3, 4)
    1.2566
    >>> p.replace(rod=0.05)
    Traceback (most recent call last):
    ...
    ValueError: rod (50 mm) must be narrower than the bore (40 mm)

    """

    # supply and tank (docs/plant.md eq. 5)
    supply_pressure: float = _param(10e6, 'Pa', 1e5, 40e6,
                                    'Supply pressure p_S (the pressure valve setpoint when '
                                    'the supply is regulated).')
    tank_pressure: float = _param(0.0, 'Pa', 0.0, 1e6, 'Tank (return) pressure p_T.')
    pressure_floor: float = _param(0.0, 'Pa', -1e5, 1e6,
                                   'Cavitation floor: chamber pressures cannot be pulled '
                                   'below it (at most the tank pressure).')
    supply_tau: Optional[float] = _param(None, 's', 1e-3, 10.0,
                                         'Time constant of the first-order regulated supply; '
                                         'None = constant supply pressure.')
    # cylinder geometry (docs/plant.md eq. 3)
    bore: float = _param(0.040, 'm', 5e-3, 0.5, 'Piston (bore) diameter.')
    rod: float = _param(0.025, 'm', 0.0, 0.5, 'Rod diameter (chamber B side).')
    stroke: float = _param(0.200, 'm', 0.01, 5.0, 'Stroke L: the piston moves in [0, L].')
    dead_volume_a: float = _param(8e-5, 'm^3', 1e-7, 1e-2,
                                  'Dead volume V_A0 of chamber A (piston side, incl. line).')
    dead_volume_b: float = _param(8e-5, 'm^3', 1e-7, 1e-2,
                                  'Dead volume V_B0 of chamber B (rod side, incl. line).')
    bulk_modulus: float = _param(1.2e9, 'Pa', 1e8, 2.5e9, 'Effective oil bulk modulus beta.')
    leakage: float = _param(2e-13, 'm^3/(s Pa)', 0.0, 1e-10,
                            'Internal leakage coefficient C_Li across the piston.')
    # load (docs/plant.md eq. 4)
    mass: float = _param(100.0, 'kg', 1.0, 1e4, 'Moving mass m (piston, rod, slider, weights).')
    load_force: float = _param(500.0, 'N', -1e5, 1e5,
                               'External load force F_ext, positive against extension.')
    friction_coulomb: float = _param(200.0, 'N', 0.0, 1e5, 'Coulomb friction F_C.')
    friction_static: float = _param(300.0, 'N', 0.0, 1e5,
                                    'Static (breakaway) friction F_S, at least F_C.')
    stribeck_velocity: float = _param(0.01, 'm/s', 1e-5, 1.0, 'Stribeck velocity v_S.')
    viscous_friction: float = _param(1000.0, 'N s/m', 0.0, 1e6, 'Viscous friction b.')
    friction_v_eps: float = _param(1e-3, 'm/s', 1e-6, 0.1,
                                   'Width v_eps of the smoothed friction sign tanh(v / v_eps).')
    endstop_stiffness: float = _param(1e8, 'N/m', 1e5, 1e10, 'End-stop spring k_es.')
    endstop_damping: float = _param(1e5, 'N s/m', 0.0, 1e7, 'End-stop damper c_es.')
    # valve (docs/plant.md eqs. 1-2)
    rated_flow: float = _param(8.0 / 60000.0, 'm^3/s', 1e-6, 1e-2,
                               'Rated flow Q_N per metering edge at rated_dp (8 l/min).')
    rated_dp: float = _param(5e5, 'Pa', 1e4, 1e7,
                             'Rated pressure drop dp_N per edge (half the valve drop).')
    dp_tr: float = _param(1e5, 'Pa', 1e3, 1e6,
                          'Transition pressure drop of the smoothed square root.')
    spool_order: int = _param(2, '', 1, 2, 'Spool dynamics order: 2 (w_v, z_v) or 1 (tau_v).')
    spool_wn: float = _param(2.0 * math.pi * 60.0, 'rad/s', 2.0 * math.pi, 2.0 * math.pi * 1e3,
                             'Spool natural frequency w_v (second-order spool).')
    spool_zeta: float = _param(0.7, '', 0.05, 5.0, 'Spool damping ratio z_v (second order).')
    spool_tau: float = _param(4e-3, 's', 1e-4, 1.0, 'Spool time constant tau_v (first order).')
    overlap: float = _param(0.0, '', 0.0, 0.5,
                            'Spool overlap s0 (dead band, fraction of the spool travel).')
    # sampled interface (docs/plant.md "Sampled interface")
    sample_time: float = _param(1e-3, 's', 1e-4, 0.1, 'Sample time T_s of the loop.')
    substeps: int = _param(10, '', 1, 1000, 'RK4 substeps per sample (h = T_s / substeps).')
    dac_bits: int = _param(16, '', 8, 24, 'D/A resolution over +-10 V (the command).')
    adc_bits: int = _param(16, '', 8, 24, 'A/D resolution over +-10 V (the transducers).')
    position_range: float = _param(0.225, 'm', 1e-3, 10.0,
                                   'Position transducer: this travel gives 10 V.')
    position_noise: float = _param(5e-6, 'm', 0.0, 1e-2, 'Position noise standard deviation.')
    force_range: float = _param(1e4, 'N', 1.0, 1e7, 'Force transducer: this force gives 10 V.')
    force_noise: float = _param(5.0, 'N', 0.0, 1e4, 'Force noise standard deviation.')
    pressure_range: float = _param(40e6, 'Pa', 1e5, 1e9,
                                   'Pressure transducers: this pressure gives 10 V.')
    pressure_noise: float = _param(2e4, 'Pa', 0.0, 1e7, 'Pressure noise standard deviation.')

    def __post_init__(self) -> None:
        """Check every value against its range, then the combinations."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'supply_tau' and value is None:
                continue
            integer = f.type is int
            _check_range(f.name, value, f.metadata, integer)
            if integer:
                object.__setattr__(self, f.name, int(value))
        if self.rod >= self.bore:
            raise ValueError(f'rod ({self.rod * 1e3:g} mm) must be narrower than the bore '
                             f'({self.bore * 1e3:g} mm)')
        if self.supply_pressure <= self.tank_pressure:
            raise ValueError(f'supply_pressure ({self.supply_pressure:g} Pa) must exceed '
                             f'tank_pressure ({self.tank_pressure:g} Pa)')
        if self.pressure_floor > self.tank_pressure:
            raise ValueError(f'pressure_floor ({self.pressure_floor:g} Pa) must not exceed '
                             f'tank_pressure ({self.tank_pressure:g} Pa)')
        if self.friction_static < self.friction_coulomb:
            raise ValueError(f'friction_static ({self.friction_static:g} N) must be at least '
                             f'friction_coulomb ({self.friction_coulomb:g} N)')
        if self.position_range < self.stroke:
            raise ValueError(f'position_range ({self.position_range:g} m) must cover the '
                             f'stroke ({self.stroke:g} m)')
        rate, source = self.stiffest_rate()
        if rate * self.substep > RK4_LIMIT:
            need = math.ceil(rate * self.sample_time / RK4_LIMIT)
            raise ValueError(f'substep {self.substep:.3g} s is too long for RK4: the {source} '
                             f'mode (~{rate:.3g} 1/s) gives |lambda h| = '
                             f'{rate * self.substep:.2f} > {RK4_LIMIT}; use substeps >= {need}')

    # ----------------------------------------------------------------- derived
    @property
    def area_a(self) -> float:
        """Return the piston-side area A_A = pi bore^2 / 4 [m^2]."""
        return math.pi * self.bore ** 2 / 4.0

    @property
    def area_b(self) -> float:
        """Return the rod-side annulus area A_B = pi (bore^2 - rod^2) / 4 [m^2]."""
        return math.pi * (self.bore ** 2 - self.rod ** 2) / 4.0

    @property
    def kv(self) -> float:
        """Return the edge flow coefficient K_v = Q_N / sqrt(dp_N) [m^3/(s sqrt(Pa))]."""
        return self.rated_flow / math.sqrt(self.rated_dp)

    @property
    def substep(self) -> float:
        """Return the RK4 step h = sample_time / substeps [s]."""
        return self.sample_time / self.substeps

    @property
    def regulated_supply(self) -> bool:
        """Return True when the supply pressure is a state (first-order regulated supply)."""
        return self.supply_tau is not None

    @property
    def n_states(self) -> int:
        """Return the state dimension: 6, or 7 with the regulated supply."""
        return layout.N_STATES + (1 if self.regulated_supply else 0)

    def volumes(self, position: float) -> Tuple[float, float]:
        """Return the chamber volumes ``(V_A, V_B)`` at ``position`` (docs/plant.md eq. 3)."""
        return (self.dead_volume_a + self.area_a * position,
                self.dead_volume_b + self.area_b * (self.stroke - position))

    def natural_frequency(self, position: Optional[float] = None) -> float:
        """
        Return the hydraulic natural frequency w_h [rad/s] at ``position`` (default mid-stroke).

        ``w_h^2 = (beta / m) (A_A^2 / V_A + A_B^2 / V_B)`` (docs/plant.md, "What it implies").
        """
        x = self.stroke / 2.0 if position is None else position
        v_a, v_b = self.volumes(x)
        return math.sqrt(self.bulk_modulus / self.mass
                         * (self.area_a ** 2 / v_a + self.area_b ** 2 / v_b))

    def stiffest_rate(self) -> Tuple[float, str]:
        """
        Return an estimate of the largest eigenvalue magnitude [1/s] and the mode it belongs to.

        Candidates (docs/plant.md "Integration"): a chamber filling through an open edge near zero
        pressure drop, ``beta K_v / (V_0 sqrt(dp_tr))``; the friction sign at rest,
        ``(F_S / v_eps + b) / m``; the end stops, ``c_es / m`` and ``sqrt(k_es / m)``; the
        hydraulic resonance at the stroke ends; the spool.
        """
        v_min = min(self.dead_volume_a, self.dead_volume_b)
        spool = self.spool_wn if self.spool_order == 2 else 1.0 / self.spool_tau
        candidates = {
            'orifice/chamber': self.bulk_modulus * self.kv / (v_min * math.sqrt(self.dp_tr)),
            'friction': (self.friction_static / self.friction_v_eps + self.viscous_friction)
            / self.mass,
            'end-stop damper': self.endstop_damping / self.mass,
            'end-stop spring': math.sqrt(self.endstop_stiffness / self.mass),
            'hydraulic resonance': max(self.natural_frequency(0.0),
                                       self.natural_frequency(self.stroke)),
            'spool': spool,
        }
        source = max(candidates, key=candidates.get)
        return candidates[source], source

    # ----------------------------------------------------------------- helpers
    def replace(self, **changes: Any) -> 'PlantParams':
        """Return a new, validated copy with ``changes`` applied (unknown names: ValueError)."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise ValueError(f'unknown plant parameter(s): {", ".join(unknown)}')
        return dc_replace(self, **changes)

    def packed(self) -> np.ndarray:
        """Return the float64 vector the compiled kernels read (index names in ``layout``)."""
        cached = self.__dict__.get('_packed')
        if cached is None:
            cached = self._pack()
            object.__setattr__(self, '_packed', cached)
        return cached.copy()

    def _pack(self) -> np.ndarray:
        """Build the packed vector (see :meth:`packed`)."""
        p = np.zeros(layout.N_PACKED)
        p[layout.K_AREA_A] = self.area_a
        p[layout.K_AREA_B] = self.area_b
        p[layout.K_STROKE] = self.stroke
        p[layout.K_VOL_A0] = self.dead_volume_a
        p[layout.K_VOL_B0] = self.dead_volume_b
        p[layout.K_BETA] = self.bulk_modulus
        p[layout.K_LEAK] = self.leakage
        p[layout.K_MASS] = self.mass
        p[layout.K_LOAD] = self.load_force
        p[layout.K_SUPPLY] = self.supply_pressure
        p[layout.K_TANK] = self.tank_pressure
        p[layout.K_FLOOR] = self.pressure_floor
        p[layout.K_SUPPLY_TAU] = 0.0 if self.supply_tau is None else self.supply_tau
        p[layout.K_KV] = self.kv
        p[layout.K_DP_TR] = self.dp_tr
        p[layout.K_ORDER] = float(self.spool_order)
        p[layout.K_WN] = self.spool_wn
        p[layout.K_ZETA] = self.spool_zeta
        p[layout.K_TAU] = self.spool_tau
        p[layout.K_OVERLAP] = self.overlap
        p[layout.K_FC] = self.friction_coulomb
        p[layout.K_FS] = self.friction_static
        p[layout.K_VS] = self.stribeck_velocity
        p[layout.K_B] = self.viscous_friction
        p[layout.K_VEPS] = self.friction_v_eps
        p[layout.K_KES] = self.endstop_stiffness
        p[layout.K_CES] = self.endstop_damping
        return p


def describe() -> Dict[str, Dict[str, Any]]:
    """Return, per field, its default, unit, valid range (low, high) and description."""
    return {f.name: {'default': f.default, 'unit': f.metadata['unit'],
                     'low': f.metadata['low'], 'high': f.metadata['high'],
                     'doc': f.metadata['doc']}
            for f in fields(PlantParams)}


def _check_range(name: str, value: Any, meta: Dict[str, Any], integer: bool) -> None:
    """Raise ValueError unless ``value`` is a finite number (an int if ``integer``) in range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{name} must be a number, got {value!r}')
    if integer and not float(value).is_integer():
        raise ValueError(f'{name} must be an integer, got {value!r}')
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    low, high = meta['low'], meta['high']
    if not low <= value <= high:
        unit = f' {meta["unit"]}' if meta['unit'] else ''
        raise ValueError(f'{name} = {value:g}{unit} is outside [{low:g}, {high:g}]')
