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
Valve-controlled cylinder physics, sensors and integrator (no ROS imports).

The simulated test stand of docs/plant.md: a 4/3 proportional valve (second- or first-order
spool, optional overlap), four turbulent metering edges, two compressible chambers with dead
volumes, leakage and a cavitation floor, a piston with mass, Stribeck and viscous friction,
load force and end stops, and an optional regulated supply; sampled through a D/A, noisy
16-bit transducers and RK4 substeps.

Modules, one concept each: ``params`` (the validated parameter set), ``layout`` (state and
parameter indices), ``valve``, ``orifice``, ``chambers``, ``friction``, ``endstops``,
``supply`` (the equations), ``dynamics`` (the assembled right-hand side), ``integrator``
(RK4 per sample), ``jit`` (plain Python and numba from one source), ``sensors`` (D/A, A/D,
transducers), ``stand`` (the sampled interface), ``linearise`` (small-signal model).
"""

from servo_ident.plant.dynamics import (dynamics, dynamics_reference, equilibrium_pressure,
                                        initial_state)
from servo_ident.plant.integrator import rk4_run, rk4_run_fast, rk4_sample, rk4_sample_fast
from servo_ident.plant.jit import HAVE_NUMBA
from servo_ident.plant.linearise import jacobian, linearise, LinearModel, operating_point
from servo_ident.plant.params import describe, PlantParams
from servo_ident.plant.sensors import dac_output, quantise, Transducer
from servo_ident.plant.stand import Measurement, TestStand

__all__ = [
    'HAVE_NUMBA', 'LinearModel', 'Measurement', 'PlantParams', 'TestStand', 'Transducer',
    'dac_output', 'describe', 'dynamics', 'dynamics_reference', 'equilibrium_pressure',
    'initial_state', 'jacobian', 'linearise', 'operating_point', 'quantise', 'rk4_run',
    'rk4_run_fast', 'rk4_sample', 'rk4_sample_fast',
]
