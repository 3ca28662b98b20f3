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
Loop analysis of a design on an identified ARX model, with python-control (docs/tuning.md).

The identified model ``G(z) = z^-d B(z^-1) / A(z^-1)`` (docs/estimators.md section 1) and a
design ``C(z) = Q(z^-1) / ((1 - z^-1) R~(z^-1))`` (``servo_ident.control.design``) become
discrete ``control.TransferFunction`` objects with ``dt = T0``; the open loop is
``L = C G``. From it:

* :func:`stability_margins` - gain margin, phase margin and delay margin of ``L`` with their
  crossover frequencies, and whether the closed loop is stable;
* :func:`closed_loop_step` - the response of ``T = L / (1 + L)`` to a unit reference step;
* :func:`bode_data` - magnitude and phase of ``G(e^{j w T0})`` on a log-spaced grid.

The delay margin is the extra pure delay the loop tolerates at the gain crossover,
``DM = PM / w_gc`` (PM in radians, ``w_gc`` in rad/s), reported in seconds and in samples.
These functions cost milliseconds: they are for reports and the demo, not the control cycle
(``servo_ident.control.closed_loop`` is the per-cycle check).
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple
import warnings

import control
import numpy as np

from servo_ident.control.closed_loop import design_polynomial
from servo_ident.control.design import Design
from servo_ident.control.model import ArxModel
from servo_ident.control.polynomials import poly_roots


def _z_polynomials(num_zinv, den_zinv) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return ``(num, den)`` in descending powers of ``z`` for a ratio given in ``z^-1``.

    ``sum n_i z^-i / sum d_i z^-i`` times ``z^N / z^N`` with ``N`` the larger degree: both
    arrays padded at the end to ``N + 1`` coefficients read as descending powers of ``z``.
    """
    num = np.asarray(num_zinv, dtype=float)
    den = np.asarray(den_zinv, dtype=float)
    size = max(num.size, den.size)
    return (np.concatenate([num, np.zeros(size - num.size)]),
            np.concatenate([den, np.zeros(size - den.size)]))


def model_tf(model: ArxModel) -> control.TransferFunction:
    """Return ``G(z) = z^-d B(z^-1) / A(z^-1)`` as a discrete transfer function (dt = T0)."""
    num, den = _z_polynomials(model.bd, model.a)
    return control.tf(num, den, model.T0)


def controller_tf(design: Design) -> control.TransferFunction:
    """Return ``C(z) = Q(z^-1) / ((1 - z^-1) R~(z^-1))`` as a discrete transfer function."""
    r = np.convolve([1.0, -1.0], design.r)
    num, den = _z_polynomials(design.q, r)
    return control.tf(num, den, design.T0)


def loop_tf(model: ArxModel, design: Design) -> control.TransferFunction:
    """Return the open loop ``L = C G`` (model and design must share T0)."""
    if not math.isclose(model.T0, design.T0, rel_tol=1e-12):
        raise ValueError(f'model T0 {model.T0!r} and design T0 {design.T0!r} differ')
    return controller_tf(design) * model_tf(model)


@dataclass(frozen=True)
class Margins:
    """
    Stability margins of the loop ``L = C G`` (python-control ``stability_margins``).

    Attributes
    ----------
    gain_margin : float
        Factor by which the loop gain may grow before instability (``inf`` if the phase
        never crosses -180 deg); ``gain_margin_db = 20 log10(gain_margin)``.
    phase_margin : float
        ``180 + angle L(e^{j w_gc T0})`` in degrees at the gain crossover (``inf`` if
        ``|L|`` never crosses 1).
    delay_margin : float
        ``PM [rad] / w_gc`` in seconds; ``delay_margin_samples`` is it divided by T0.
    phase_crossover, gain_crossover : float
        ``w_pc`` and ``w_gc`` in rad/s (nan when there is none).
    stable : bool
        Every closed-loop pole strictly inside the unit circle.
    spectral_radius : float
        Largest closed-loop pole modulus.

    """

    gain_margin: float
    gain_margin_db: float
    phase_margin: float
    delay_margin: float
    delay_margin_samples: float
    phase_crossover: float
    gain_crossover: float
    stable: bool
    spectral_radius: float

    def as_dict(self) -> dict:
        """Return the margins as JSON-ready plain values (``None`` for inf / nan)."""
        out = {}
        for name, value in self.__dict__.items():
            if isinstance(value, bool):
                out[name] = value
            else:
                out[name] = float(value) if math.isfinite(value) else None
        return out


def stability_margins(model: ArxModel, design: Design) -> Margins:
    """
    Return the :class:`Margins` of ``design`` on ``model`` (docs/tuning.md).

    Gain and phase margins are python-control's (the smallest over all crossovers), plus
    the phase crossover at the Nyquist frequency ``z = -1`` where ``L`` is real; the delay
    margin is ``PM / w_gc`` at the gain crossover that sets the phase margin.
    """
    poles = poly_roots(design_polynomial(model, design))
    radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    return loop_margins(loop_tf(model, design), radius)


def plant_margins(plant: control.TransferFunction, design: Design) -> Margins:
    """
    Return the :class:`Margins` of ``design`` on any discrete ``plant`` (dt = design T0).

    As :func:`stability_margins`; the closed-loop poles are those of ``L / (1 + L)``
    (python-control ``feedback``), e.g. for the sampled linearised plant.
    """
    if not math.isclose(float(plant.dt), design.T0, rel_tol=1e-12):
        raise ValueError(f'plant dt {plant.dt!r} and design T0 {design.T0!r} differ')
    loop = controller_tf(design) * control.tf(plant)
    poles = np.atleast_1d(control.poles(control.feedback(loop, 1)))
    radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    return loop_margins(loop, radius)


def loop_margins(loop: control.TransferFunction, radius: float) -> Margins:
    """Return the :class:`Margins` of the discrete open loop ``loop`` (closed-loop radius)."""
    T0 = float(loop.dt)
    with warnings.catch_warnings():
        # the high-order loop makes python-control fall back from 'poly' to its frequency
        # response ('frd'): the method we want here anyway, not a problem to report
        warnings.filterwarnings('ignore', message='stability_margins: Falling back',
                                category=UserWarning)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(loop)
    gm, pm, wpc, wgc = (float(v) for v in (gm, pm, wpc, wgc))
    # At the Nyquist frequency L(-1) is real; python-control's crossing search stops short
    # of the end of the grid, so a phase of exactly -180 deg there is added by hand.
    l_nyq = complex(loop(-1.0)).real
    gm_nyq = -1.0 / l_nyq if math.isfinite(l_nyq) and l_nyq < 0.0 else math.inf
    if gm_nyq < (gm if math.isfinite(gm) else math.inf):
        gm, wpc = -1.0 / l_nyq, math.pi / T0
    if math.isfinite(pm) and math.isfinite(wgc) and wgc > 0.0:
        dm = math.radians(pm) / wgc
    else:
        dm = math.inf
    gm_db = 20.0 * math.log10(gm) if gm > 0.0 and math.isfinite(gm) else (
        math.inf if gm == math.inf else math.nan)
    return Margins(gain_margin=gm, gain_margin_db=gm_db, phase_margin=pm, delay_margin=dm,
                   delay_margin_samples=dm / T0, phase_crossover=wpc,
                   gain_crossover=wgc, stable=radius < 1.0, spectral_radius=radius)


def closed_loop_tf(model: ArxModel, design: Design) -> control.TransferFunction:
    """Return the reference-to-output transfer function ``T = C G / (1 + C G)``."""
    return control.feedback(loop_tf(model, design), 1)


def closed_loop_step(model: ArxModel, design: Design,
                     duration: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return ``(t, y)``: the output for a unit reference step at ``t = 0`` over ``duration`` s.

    Samples ``t = k T0``, ``k = 0 .. round(duration / T0)``.
    """
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f'duration must be > 0 s, got {duration!r}')
    n = int(round(duration / model.T0))
    t = np.arange(n + 1) * model.T0
    resp = control.step_response(closed_loop_tf(model, design), T=t)
    return np.asarray(resp.time, dtype=float), np.asarray(resp.outputs, dtype=float).ravel()


def frequency_grid(f_min: float = 0.1, f_max: float = 20.0, n: int = 200) -> np.ndarray:
    """Return ``n`` log-spaced frequencies in Hz from ``f_min`` to ``f_max``."""
    if not (0.0 < f_min < f_max) or n < 2:
        raise ValueError(f'need 0 < f_min < f_max and n >= 2, got {f_min!r}, {f_max!r}, {n!r}')
    return np.logspace(math.log10(f_min), math.log10(f_max), n)


def bode_data(model: ArxModel, f_min: float = 0.1, f_max: Optional[float] = None,
              n: int = 200) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return ``(f, magnitude, phase_deg)`` of ``G(e^{j 2 pi f T0})`` on a log grid.

    ``f_max`` defaults to 0.9 times the Nyquist frequency ``1 / (2 T0)``; the phase is
    unwrapped along the grid.
    """
    f = frequency_grid(f_min, 0.45 / model.T0 if f_max is None else f_max, n)
    resp = control.frequency_response(model_tf(model), 2.0 * np.pi * f)
    g = np.asarray(resp.complex, dtype=complex).ravel()
    return f, np.abs(g), np.degrees(np.unwrap(np.angle(g)))
