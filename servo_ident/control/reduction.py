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
The plant's linearisation reduced to the identified ARX structure, and model error.

:func:`reduce_to_arx` answers "which ARX(na, nb, d) at sample time T0 is closest to the
plant?" - the oracle for what an identifier can at best deliver:

1. ZOH-discretise the continuous linearisation (``servo_ident.plant.linearise``) at T0
   with ``control.c2d`` - the command is held over each sample as on the stand
   (docs/plant.md, sampled interface), so the sampled plant is exactly this
   discrete system;
2. fit ``theta`` to its frequency response ``G(e^{j w T0})`` on a log-spaced grid over the
   loop's band (default 0.1-20 Hz). ``A G - z^-d B = 0`` is linear in ``theta`` (Levy's
   equation error); Sanathanan-Koerner iterations divide each row by ``|G| |A_prev|`` so
   the fit approaches the minimum of the relative output error ``G_id / G - 1`` instead
   (default 10 iterations).

Why this and not balanced truncation or a time-domain fit (measured by
``python -m servo_ident.studies.orders`` on the default stand, ARX(3, 3), 0.1-20 Hz):
the linearisation has six states, and balanced truncation to the integrator plus two
states keeps the slow real pole (-0.5 1/s) and splits the hydraulic resonance pair (Hankel
singular values 0.124, 0.0108, 0.0104, ...), error 0.335 at 1 ms; the least-squares
fit of the noise-free response to a PRBS weighs the samples, i.e. the high frequencies
of the one-step error, error 0.85 at 1 ms and 0.13 at 5 ms. The frequency fit targets
the error :func:`model_error` measures over the band the controller cares about:
0.0059 at 1 ms, 0.0024 at 5 ms.

:func:`model_error` measures over a log-spaced grid of ``n`` frequencies in the band:

* ``norm='relative'`` (default): ``sqrt(mean_k |G_id(w_k) / G_true(w_k) - 1|^2)``, the RMS
  of the pointwise relative error. The cylinder is an integrator, ``|G|`` falls by 200
  from 0.1 to 20 Hz, so this is the norm that weighs every frequency of the band alike;
* ``norm='absolute'``: ``||G_id - G_true||_2 / ||G_true||_2``, the Euclidean norms of the
  complex responses at the grid points; for an integrating plant it is dominated by the
  lowest frequencies.

Both are 0 for the true model and ``|c|`` for a gain error ``G_id = (1 + c) G_true``.
"""

import math
from typing import Sequence, Tuple, Union

import control
import numpy as np

from servo_ident.control.model import ArxModel
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.plant.linearise import LinearModel

DEFAULT_BAND = (0.1, 20.0)
"""The loop's band [Hz] over which models are compared."""
DEFAULT_POINTS = 200
"""Grid points of the band (log-spaced)."""

NORMS = ('relative', 'absolute')
"""The norms :func:`model_error` offers."""

Plant = Union[LinearModel, ArxModel, control.LTI]


def band_grid(band: Sequence[float] = DEFAULT_BAND, n: int = DEFAULT_POINTS) -> np.ndarray:
    """Return ``n`` log-spaced angular frequencies [rad/s] over ``band`` [Hz]."""
    f_lo, f_hi = (float(v) for v in band)
    if not (0.0 < f_lo < f_hi) or int(n) < 2:
        raise ValueError(f'band must be 0 < f_lo < f_hi Hz and n >= 2, got {band!r}, {n!r}')
    return 2.0 * np.pi * np.logspace(math.log10(f_lo), math.log10(f_hi), int(n))


def sampled_plant(plant: Plant, T0: float) -> control.LTI:
    """
    Return ``plant`` as a discrete python-control system at sample time ``T0``.

    A :class:`LinearModel` or a continuous ``control`` system is ZOH-discretised with
    ``control.c2d``; an :class:`ArxModel` or a discrete system must already have ``T0``.
    """
    if not (isinstance(T0, (int, float)) and math.isfinite(T0) and T0 > 0.0):
        raise ValueError(f'T0 must be > 0 s, got {T0!r}')
    if isinstance(plant, LinearModel):
        plant = control.ss(plant.a, plant.b, plant.c, plant.d)
    if isinstance(plant, ArxModel):
        from servo_ident.control.analysis import model_tf
        plant = model_tf(plant)
    if not isinstance(plant, control.LTI):
        raise ValueError(f'plant must be a LinearModel, ArxModel or control system, '
                         f'got {type(plant).__name__}')
    if plant.isctime(strict=True):
        return control.c2d(plant, T0, method='zoh')
    if not math.isclose(float(plant.dt), T0, rel_tol=1e-12):
        raise ValueError(f'discrete plant has dt = {plant.dt!r}, not T0 = {T0!r}')
    return plant


def frequency_response(plant: Plant, T0: float, omega: np.ndarray) -> np.ndarray:
    """Return the sampled plant's ``G(e^{j omega T0})`` at ``omega`` [rad/s]."""
    sys = sampled_plant(plant, T0)
    resp = control.frequency_response(sys, np.asarray(omega, dtype=float))
    return np.asarray(resp.complex, dtype=complex).ravel()


def arx_response(theta, structure: ArxStructure, T0: float, omega: np.ndarray) -> np.ndarray:
    """Return ``z^-d B / A`` of ``theta`` at ``z = e^{j omega T0}``."""
    s = structure
    return ArxModel(theta, na=s.na, nb=s.nb, d=s.d, T0=T0).frequency_response(omega)


def _basis(structure: ArxStructure, omega: np.ndarray,
           T0: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``e^{-j w T0 i}``, i = 1..na, and ``e^{-j w T0 (d + j)}``, j = 1..nb."""
    zinv = np.exp(-1j * omega * T0)[:, None]
    return (zinv ** np.arange(1, structure.na + 1),
            zinv ** (structure.d + np.arange(1, structure.nb + 1)))


def fit_arx_response(g: np.ndarray, omega: np.ndarray, structure: ArxStructure, T0: float,
                     iterations: int = 10) -> np.ndarray:
    """
    Return ``theta`` whose ARX response fits ``g`` at ``omega`` (Levy + Sanathanan-Koerner).

    Row ``k``: ``-g_k sum a_i zk^-i + sum b_j zk^-(d+j) = g_k`` (from ``A G = z^-d B``),
    real and imaginary parts stacked, each divided by ``|g_k| |A_prev(zk)|`` (``A_prev``
    of the previous iteration, 1 for the first), solved by least squares. Its fixed point
    is close to the minimum of the relative error ``|G_id / g - 1|`` of :func:`model_error`
    (SK is not exactly the nonlinear least-squares optimum). A response that is exactly
    ARX of this structure satisfies every row, so the first solve already returns it.
    """
    g = np.asarray(g, dtype=complex).ravel()
    omega = np.asarray(omega, dtype=float).ravel()
    if g.shape != omega.shape or g.size * 2 < structure.n_params:
        raise ValueError('need one response value per frequency and at least n_params / 2 '
                         'frequencies')
    za, zb = _basis(structure, omega, T0)
    m = np.hstack([-g[:, None] * za, zb])
    g_abs = np.maximum(np.abs(g), np.finfo(float).tiny)
    weight = g_abs.copy()
    theta = np.zeros(structure.n_params)
    for _ in range(max(int(iterations), 0) + 1):
        mw = m / weight[:, None]
        gw = g / weight
        rows = np.vstack([mw.real, mw.imag])
        rhs = np.concatenate([gw.real, gw.imag])
        scale = np.linalg.norm(rows, axis=0)
        scale[scale == 0.0] = 1.0
        theta = np.linalg.lstsq(rows / scale, rhs, rcond=None)[0] / scale
        a_resp = 1.0 + za @ theta[:structure.na]
        weight = np.maximum(np.abs(a_resp), 1e-12) * g_abs
    return theta


def reduce_to_arx(plant: Plant, structure: ArxStructure, T0: float,
                  band: Sequence[float] = DEFAULT_BAND, n: int = DEFAULT_POINTS,
                  iterations: int = 10) -> np.ndarray:
    """
    Return the ARX ``theta`` of ``structure`` closest to ``plant`` sampled at ``T0``.

    ``plant`` is ZOH-discretised (see the module docstring) and its response fitted over
    ``band`` [Hz] with :func:`fit_arx_response`.
    """
    omega = band_grid(band, n)
    return fit_arx_response(frequency_response(plant, T0, omega), omega, structure, T0,
                            iterations)


def model_error(theta, structure: ArxStructure, T0: float, true_plant: Plant,
                band: Sequence[float] = DEFAULT_BAND, n: int = DEFAULT_POINTS,
                norm: str = 'relative') -> float:
    """
    Return the error of the ARX model ``theta`` against ``true_plant`` over ``band`` [Hz].

    ``G_id`` is the ARX model ``theta`` of ``structure`` at ``T0``; ``G_true`` the sampled
    ``true_plant`` (ZOH for a continuous plant), both at ``n`` log-spaced frequencies.
    ``norm='relative'``: ``sqrt(mean |G_id / G_true - 1|^2)``; ``norm='absolute'``:
    ``||G_id - G_true||_2 / ||G_true||_2`` (see the module docstring).
    """
    if norm not in NORMS:
        raise ValueError(f'norm must be one of {", ".join(NORMS)}, got {norm!r}')
    omega = band_grid(band, n)
    g_true = frequency_response(true_plant, T0, omega)
    g_id = arx_response(theta, structure, T0, omega)
    if norm == 'relative':
        return float(np.sqrt(np.mean(np.abs(g_id / g_true - 1.0) ** 2)))
    return float(np.linalg.norm(g_id - g_true) / np.linalg.norm(g_true))
