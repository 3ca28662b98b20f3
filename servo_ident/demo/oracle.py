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
The demo's oracle: the true plant, reduced to the identified ARX structure.

The oracle run applies the MIAC's rule and targets (``tuning: model``) to the plant as if it
were known, and redesigns at the change. "The plant" is its small-signal model
(``servo_ident.plant.linearise``, docs/plant.md) at the demo's operating point: the piston
at rest at the reference offset (mid-stroke), the load force as configured, once with the
nominal and once with the changed parameters. It is reduced to the identified structure
(ARX(3, 3) at T0 = 1 ms in config/demo.yaml) in two steps (:func:`oracle_theta`):

1. ZOH-sample it at T0 (``control.c2d``) and cancel every pole-zero pair closer in the
   z-plane than the MIAC's ``common_factor_tol`` (default 0.01), keeping the gain above the
   pair (:func:`cancel_common_factors`). On the default stand these are the regulated
   supply's exact pair (z = 0.967) and the leakage's lag-lead (pole 0.99950, zero 0.99967,
   s = -0.50 and -0.33 1/s, below 0.1 Hz): an ARX fit keeps them as a near common factor,
   which the design rule refuses (docs/tuning.md: ``A (1 - z^-1)`` and ``B`` nearly share
   a root) and which no identifier resolves from 20 s of closed-loop data;
2. fit the rest over the loop's band (0.1-20 Hz) with
   :func:`servo_ident.control.reduction.reduce_to_arx` (Sanathanan-Koerner).

The cost of step 1 is the lag-lead's gain error at the bottom of the band: the oracle's
model error against the full linearisation is about 0.08 (relative norm), while the best
ARX of the structure without the cancellation (the floor, :func:`floor_theta`) reaches
0.006. Both figures are in summary.json.
"""

import math
from typing import Any, Mapping, Optional, Sequence, Tuple

import control
import numpy as np

from servo_ident.control.reduction import DEFAULT_BAND, reduce_to_arx, sampled_plant
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.plant.linearise import linearise, LinearModel

DEFAULT_COMMON_FACTOR_TOL = 1e-2
"""The MIAC's default ``common_factor_tol`` (servo_ident.nodes.miac_params)."""


def true_plants(plant_cfg: Mapping[str, Any], change: Mapping[str, float],
                position: float) -> Tuple[LinearModel, LinearModel]:
    """
    Return the linearised plant before and after ``change`` at ``position`` [m], at rest.

    ``plant_cfg`` is the plant node's configuration (``servo_ident.demo.runners.node_config``);
    the load force and the other parameters are taken from it.
    """
    from servo_ident.nodes.plant_config import plant_params
    params = plant_params(plant_cfg)
    fields = {k: v for k, v in change.items() if hasattr(params, k)}
    return linearise(params, position), linearise(params.replace(**fields), position)


def cancel_common_factors(plant, T0: float,
                          tol: float = DEFAULT_COMMON_FACTOR_TOL) -> control.TransferFunction:
    """
    Return the ZOH-sampled ``plant`` without its pole-zero pairs closer than ``tol``.

    The closest pair is removed first, then the next, while one is closer than ``tol`` in
    the z-plane; the integrator's pole ``z = 1`` is kept. The pair ``(z - z0) / (z - p0)``
    becomes 1, its gain well above both corner frequencies, so the rest of the response is
    unchanged.
    """
    sysd = sampled_plant(plant, T0)
    zeros = list(np.atleast_1d(control.zeros(sysd)))
    poles = list(np.atleast_1d(control.poles(sysd)))
    num, den = control.tfdata(control.tf(sysd))
    num, den = np.trim_zeros(np.asarray(num[0][0], dtype=float), 'f'), np.asarray(den[0][0])
    gain = num[0] / den[0]
    while zeros and poles:
        dist, i, j = min((abs(p - z), i, j) for i, p in enumerate(poles)
                         for j, z in enumerate(zeros) if abs(p - 1.0) > 1e-9)
        if not dist < tol:
            break
        poles.pop(i)
        zeros.pop(j)
    return control.tf(np.real(np.poly(zeros)) * gain, np.real(np.poly(poles)), T0)


def oracle_theta(plant, structure: ArxStructure, T0: float,
                 band: Sequence[float] = DEFAULT_BAND,
                 tol: float = DEFAULT_COMMON_FACTOR_TOL) -> np.ndarray:
    """Return the oracle's ARX ``theta`` of ``plant`` (module docstring, steps 1-2)."""
    return reduce_to_arx(cancel_common_factors(plant, T0, tol), structure, T0, band)


def floor_theta(plant, structure: ArxStructure, T0: float,
                band: Sequence[float] = DEFAULT_BAND) -> np.ndarray:
    """Return the best ARX of ``structure`` to ``plant`` over ``band`` (no cancellation)."""
    return reduce_to_arx(plant, structure, T0, band)


def redesign_events(change_time: float, theta_after: Sequence[float],
                    change: Mapping[str, float]) -> Optional[dict]:
    """Return the oracle run's MIAC events: the changed plant's model at the change."""
    if not change or not math.isfinite(change_time):
        return None
    return {change_time: {'model_theta': [float(v) for v in theta_after]}}
