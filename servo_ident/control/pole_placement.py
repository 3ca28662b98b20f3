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
Pole-placement design from the identified model (docs/tuning.md, rules: the default).

Solve the Diophantine equation ``A (1 - z^-1) R~ + z^-d B Q = D`` for the controller
``(1 - z^-1) R~ u = Q e``; it cancels nothing, so it serves the integrating cylinder.

``structure='minimal'`` (default) takes the controller of minimal degree that places every
closed-loop pole: ``R~`` monic of degree ``nb + d - 1``, ``Q`` of degree ``na``; the equation is
then a square Sylvester system of size ``n = na + nb + d``. For ``na = nb = 2, d = 0`` this is
docs/tuning.md's 4x4 system in ``(q0, q1, q2, gamma)``; for the plant's ARX(3) it is a PID with a
second-order ``R~`` and a third ``Q`` coefficient (``Design.is_pid`` is False).

``structure='pid'`` keeps ``R~ = 1 + gamma z^-1``, ``Q = q0 + q1 z^-1 + q2 z^-2``. Where that
controller is of minimal degree (``na <= 2``, ``nb + d <= 2``) it is the exact design above.
For a higher-order model four poles are placed exactly (the dominant pair and the next pair)
and the remaining ``max(na, nb + d) - 2`` are left free: ``A (1 - z^-1)(1 + gamma z^-1) +
z^-d B Q = D4 F`` with an unknown monic ``F``, still a square linear system. The free poles are
reported in ``Design.poles`` and ``Design.note``; the supervisor checks them like any other.

Desired poles (all in the z-plane; the closed loop has exactly these):

1. the dominant pair of natural frequency ``omega`` and damping ``zeta`` (docs/tuning.md's ``d1``,
   ``d2``; default 2 pi 5 rad/s and 0.9);
2. every lightly damped open-loop pair of ``A`` faster than ``omega`` (the hydraulic
   resonance, ~59 Hz, zeta ~0.02-0.1) is kept at its natural frequency with its damping
   raised to ``resonance_zeta`` (default 0.2); better damped fast pairs stay where they are.
   Moving the resonance to the origin instead, as the plain rule would, leaves a gain margin
   of 1.5 and a modulus margin of 0.3 on the ARX(3) of the cylinder, against about 6-7 and
   0.8 this way. A higher ``resonance_zeta`` buys robustness of frozen gains to a lower
   resonance (mass x3) with more high-frequency controller gain (noise), a lower one the
   reverse; test_tuning.py asserts the margins and the survival of docs/plant.md's mass and
   supply-pressure changes;
3. the rest at the origin.

``poles=[..]`` replaces 1 and 2 by an explicit list (conjugate pairs complete).

``nyquist_zero=True`` (minimal structure only) fixes the factor ``1 + z^-1`` in ``Q``: the
controller's gain vanishes at the Nyquist frequency, ``R~`` grows by one degree and one more
pole goes to the origin. On the cylinder it cuts the noise gain from position to command
about 2.5 times for about 15 % of the gain margin.

Two implementations of the same equations: :func:`reference_pole_placement` in numpy and
LAPACK, and :func:`servo_ident.control.cycle_kernels.pole_place` in compiled float loops for
the exact design without explicit ``poles`` or ``nyquist_zero`` on ``na, nb <= 3``, ``d <= 4``
(gains equal to about 1e-13 relative; test_supervision_fast.py). :func:`pole_placement`
takes the kernel where it applies and the reference elsewhere, and for every refusal (the
reference words the reason), so the rule and the supervisor's per-cycle design agree bit for
bit.

Refusals (:class:`DesignRejected`): ``A (1 - z^-1)`` and ``z^-d B`` nearly share a root (the
Sylvester matrix is then singular: a common factor can be neither moved nor placed), or the
column-scaled Sylvester matrix has a condition number above ``cond_max``.
"""

import cmath
from functools import lru_cache
import math
from types import MappingProxyType
from typing import Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np
from scipy.linalg.lapack import dgesdd, dgesv

from servo_ident.compiled import HAVE_NUMBA
from servo_ident.control import cycle_kernels as ck
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.polynomials import poly_roots
from servo_ident.estimation.base import check_choice, check_float

RULE = 'pole_placement'
STRUCTURES = ('minimal', 'pid')
DEFAULT_OMEGA = 2.0 * math.pi * 5.0
DEFAULT_ZETA = 0.9
DEFAULT_RESONANCE_ZETA = 0.2
DEFAULT_COND_MAX = 1e8
DEFAULT_COMMON_FACTOR_TOL = 1e-3

_SUM = np.array([1.0, 1.0])


def pair_polynomial(omega: float, zeta: float, T0: float) -> np.ndarray:
    """
    Return ``[1, d1, d2]``: the discrete pole pair of natural frequency and damping.

    docs/tuning.md: ``d1 = -2 exp(-zeta w T0) cos(w T0 sqrt(1 - zeta^2))``,
    ``d2 = exp(-2 zeta w T0)``; for ``zeta > 1`` the cosine of an imaginary argument is the
    ``cosh`` of ``w T0 sqrt(zeta^2 - 1)`` (two real poles).
    """
    rad = math.exp(-zeta * omega * T0)
    c = cmath.cos(omega * T0 * cmath.sqrt(1.0 - zeta * zeta)).real
    return np.array([1.0, -2.0 * rad * c, rad * rad])


def pair_roots(omega: float, zeta: float, T0: float) -> np.ndarray:
    """Return the two roots ``exp(T0 omega (-zeta +- sqrt(zeta^2 - 1)))``."""
    root = cmath.sqrt(zeta * zeta - 1.0)
    return np.array([cmath.exp(T0 * omega * (-zeta + root)),
                     cmath.exp(T0 * omega * (-zeta - root))])


@lru_cache(maxsize=64)
def _dominant_pair(omega: float, zeta: float, T0: float):
    """Return read-only :func:`pair_polynomial` and :func:`pair_roots` (same every cycle)."""
    poly = pair_polynomial(omega, zeta, T0)
    roots = pair_roots(omega, zeta, T0)
    poly.setflags(write=False)
    roots.setflags(write=False)
    return poly, roots


def _check_poles(poles) -> np.ndarray:
    p = np.array(poles, dtype=complex).ravel()
    if not np.all(np.isfinite(p)):
        raise ValueError(f'poles must be finite, got {p.tolist()}')
    upper = np.sort_complex(p[p.imag > 0])
    lower = np.sort_complex(np.conj(p[p.imag < 0]))
    if upper.shape != lower.shape or not np.allclose(upper, lower, rtol=0, atol=1e-12):
        raise ValueError('complex poles must come in conjugate pairs')
    return p


def _poly_of_roots(roots: np.ndarray) -> np.ndarray:
    return np.real(np.poly(roots)) if roots.size else np.ones(1)


def desired_poles(model: ArxModel, *, omega: float = DEFAULT_OMEGA, zeta: float = DEFAULT_ZETA,
                  resonance_zeta: Optional[float] = DEFAULT_RESONANCE_ZETA):
    """
    Return ``(polynomial, poles)`` of the placed part of ``D`` (the rest goes to the origin).

    The dominant pair first, then the fast open-loop pairs of ``A`` with damping raised to
    ``resonance_zeta`` (None: none kept), in order of rising natural frequency.
    """
    T0 = model.T0
    poly, root = _dominant_pair(omega, zeta, T0)
    polys = [poly.copy()]
    roots = [root.copy()]
    if resonance_zeta is not None:
        for w_p, z_p in sorted(model.pole_pairs()):
            if w_p > omega:
                z_new = max(z_p, resonance_zeta)
                polys.append(pair_polynomial(w_p, z_new, T0))
                roots.append(pair_roots(w_p, z_new, T0))
    return polys, roots


def _sylvester(blocks, n: int) -> np.ndarray:
    """
    Return the (n, len(blocks)) matrix of rows 1..n of the shifted polynomials.

    ``blocks`` holds ``(polynomial, shift, sign)`` per unknown: its column is
    ``sign z^-shift polynomial`` (the ``z^0`` row is fixed by monicity and left out).
    """
    M = np.zeros((n + 1, len(blocks)))
    for col, (p, shift, sign) in enumerate(blocks):
        m = min(p.size, n + 1 - shift)
        M[shift:shift + m, col] = p[:m] if sign > 0 else -p[:m]
    return M[1:]


@lru_cache(maxsize=32)
def _exact_pattern(na1: int, nb1: int, nr: int, nq: int, n: int):
    """
    Return ``(dest, src)``: where :func:`_sylvester` puts which coefficient, by structure.

    For the exact design's columns ``z^-j A (1 - z^-1)``, ``j = 1..nr``, then ``z^-i B_d``,
    ``i = 0..nq`` (``na1``, ``nb1`` coefficients): ``M.flat[dest] = concat(ad, bd)[src]``
    builds the same matrix with two indexing calls instead of one slice per column.
    """
    cols = [(0, na1, j) for j in range(1, nr + 1)] + [(na1, nb1, i) for i in range(nq + 1)]
    dest, src = [], []
    for col, (offset, size, shift) in enumerate(cols):
        for k in range(size):
            row = shift + k - 1          # row 0 of the full matrix (z^0) is left out
            if 0 <= row < n:
                dest.append(row * len(cols) + col)
                src.append(offset + k)
    dest, src = np.array(dest, dtype=np.intp), np.array(src, dtype=np.intp)
    dest.setflags(write=False)
    src.setflags(write=False)
    return dest, src, len(cols)


def _rows(p: np.ndarray, n: int) -> np.ndarray:
    """Return coefficients 1..n of ``p`` (zero-padded)."""
    out = np.zeros(n)
    m = min(p.size - 1, n)
    out[:m] = p[1:m + 1]
    return out


def _solve(M: np.ndarray, rhs: np.ndarray, cond_max: float) -> np.ndarray:
    """Solve the column-scaled square system; refuse it when ill-conditioned (SVD)."""
    scale = np.sqrt((M * M).sum(axis=0))
    if not scale.min() > 0.0:
        raise DesignRejected(RULE, 'Sylvester matrix has a zero column (B = 0?)')
    Ms = M / scale
    # LAPACK called directly (the routines behind numpy.linalg.svd and .solve, without their
    # wrappers): the singular values for the condition number, then LU for the solution
    # (backward stable; it differs from the SVD solution by ~cond * eps, cond <= cond_max).
    sv, info = dgesdd(Ms, compute_uv=0)[1::2]
    if info != 0:
        sv = np.linalg.svd(Ms, compute_uv=False)     # raises LinAlgError
    cond = sv[0] / sv[-1] if sv[-1] > 0.0 else math.inf
    if not cond <= cond_max:
        raise DesignRejected(RULE, f'Sylvester matrix ill-conditioned (cond {cond:.3g} > '
                                   f'{cond_max:.3g}): A and B nearly share a root')
    _, _, xs, info = dgesv(Ms, rhs)
    if info != 0:
        raise DesignRejected(RULE, 'Sylvester matrix singular to working precision')
    x = xs / scale
    if not all(map(math.isfinite, x.tolist())):
        raise DesignRejected(RULE, 'Diophantine solution is not finite')
    return x


def _monic(tail: np.ndarray, length: int) -> np.ndarray:
    """Return ``[1, tail..]`` zero-padded to ``length``."""
    out = np.zeros(max(length, tail.size + 1))
    out[0] = 1.0
    out[1:tail.size + 1] = tail
    return out


@lru_cache(maxsize=64)
def _checked_targets(omega, zeta, resonance_zeta, structure, nyquist_zero, cond_max,
                     common_factor_tol):
    """Validate the scalar targets (cached: the same targets arrive every cycle)."""
    omega = check_float('omega', omega, low=0.0)
    zeta = check_float('zeta', zeta, low=0.0)
    if resonance_zeta is not None:
        resonance_zeta = check_float('resonance_zeta', resonance_zeta, low=0.0)
    check_choice('structure', structure, STRUCTURES)
    if nyquist_zero not in (True, False):
        raise ValueError(f'nyquist_zero must be True or False, got {nyquist_zero!r}')
    if nyquist_zero and structure != 'minimal':
        raise ValueError("nyquist_zero needs structure='minimal'")
    cond_max = check_float('cond_max', cond_max, low=1.0)
    common_factor_tol = check_float('common_factor_tol', common_factor_tol, low=0.0,
                                    low_open=False)
    return omega, zeta, resonance_zeta, cond_max, common_factor_tol


def checked_targets(*, omega: float = DEFAULT_OMEGA, zeta: float = DEFAULT_ZETA,
                    resonance_zeta: Optional[float] = DEFAULT_RESONANCE_ZETA,
                    poles: Optional[Sequence[complex]] = None, structure: str = 'minimal',
                    nyquist_zero: bool = False, cond_max: float = DEFAULT_COND_MAX,
                    common_factor_tol: float = DEFAULT_COMMON_FACTOR_TOL) -> dict:
    """
    Return the targets of :func:`pole_placement` validated, with the defaults filled in.

    ``poles`` is passed through unchecked (None or the explicit list). ValueError as
    :func:`pole_placement` raises it.
    """
    omega, zeta, resonance_zeta, cond_max, common_factor_tol = _checked_targets(
        omega, zeta, resonance_zeta, structure, nyquist_zero, cond_max, common_factor_tol)
    return {'omega': omega, 'zeta': zeta, 'resonance_zeta': resonance_zeta, 'poles': poles,
            'structure': structure, 'nyquist_zero': nyquist_zero, 'cond_max': cond_max,
            'common_factor_tol': common_factor_tol}


def dominant_pair(omega: float, zeta: float, T0: float):
    """Return the read-only ``([1, d1, d2], roots)`` of the dominant pair (cached)."""
    return _dominant_pair(omega, zeta, T0)


class KernelSetup(NamedTuple):
    """The exact design packed for :func:`~servo_ident.control.cycle_kernels.pole_place`."""

    cfg: np.ndarray
    targets: Mapping
    dominant_roots: Tuple[complex, ...]
    nq: int                              # len(Q), len(R~) and the closed-loop order
    nr: int
    n: int


@lru_cache(maxsize=64)
def _kernel_setup(na, nb, d, T0, omega, zeta, resonance_zeta, structure, nyquist_zero,
                  cond_max, common_factor_tol, max_rel_change,
                  max_fraction=1.0) -> Optional[KernelSetup]:
    pid_is_minimal = nb + d - 1 <= 1 and na <= 2
    if not HAVE_NUMBA or na > ck.MAX_NA or nb > ck.MAX_NB or d > ck.MAX_D or nyquist_zero \
            or (structure == 'pid' and not pid_is_minimal):
        return None
    poly, roots = _dominant_pair(omega, zeta, T0)
    cfg = np.zeros(ck.C_SIZE)
    cfg[[ck.C_NA, ck.C_NB, ck.C_D, ck.C_T0, ck.C_OMEGA]] = na, nb, d, T0, omega
    cfg[ck.C_RES_ZETA] = math.nan if resonance_zeta is None else resonance_zeta
    cfg[ck.C_D1], cfg[ck.C_D2] = poly[1], poly[2]
    cfg[ck.C_CF_TOL] = common_factor_tol
    cfg[ck.C_COND_MAX] = cond_max
    cfg[ck.C_PID] = structure == 'pid'
    cfg[ck.C_MAX_REL] = max_rel_change
    cfg[ck.C_MAX_FRACTION] = max_fraction
    targets = MappingProxyType({'omega': omega, 'zeta': zeta, 'resonance_zeta': resonance_zeta,
                                'structure': structure, 'nyquist_zero': nyquist_zero})
    pid = structure == 'pid'
    return KernelSetup(cfg, targets, tuple(roots.tolist()), max(3 if pid else 0, na + 1),
                       max(2 if pid else 0, nb + d), na + nb + d)


def kernel_setup(na: int, nb: int, d: int, T0: float, targets,
                 max_rel_change: float = math.inf,
                 max_fraction: float = 1.0) -> Optional[KernelSetup]:
    """
    Return the kernel's packing of the rule with ``targets`` (None: not the kernel's case).

    ``max_rel_change`` is the supervisor's rate limit and ``max_fraction`` the gain filter's
    step (the kernel also computes the limited step: the smaller of the two). ValueError
    for invalid targets, as :func:`pole_placement`.
    """
    t = checked_targets(**targets)
    if t['poles'] is not None:
        return None
    return _kernel_setup(na, nb, d, float(T0), t['omega'], t['zeta'], t['resonance_zeta'],
                         t['structure'], t['nyquist_zero'], t['cond_max'],
                         t['common_factor_tol'], float(max_rel_change), float(max_fraction))


def kernel_design(setup: KernelSetup, T0: float, out: np.ndarray) -> Design:
    """
    Return the design the kernel left in ``out``.

    The fields as :func:`reference_pole_placement` builds them: the placed poles (the
    dominant pair, the kept resonance pair, the rest at the origin), the note on a dropped
    resonance pair.
    """
    nq, nr = setup.nq, setup.nr
    coeffs = out[ck.O_CAND + 2:ck.O_CAND + 2 + nq + nr].tolist()
    head = out[:ck.O_RESONANCE + 4].tolist()
    placed = setup.dominant_roots
    if head[ck.O_KEPT]:
        re1, im1, re2, im2 = head[ck.O_RESONANCE:]
        placed += (complex(re1, im1), complex(re2, im2))
    if setup.n > len(placed):
        placed += (0j,) * (setup.n - len(placed))
    dropped = head[ck.O_DROPPED]
    note = f'{int(dropped)} resonance pair(s) did not fit and went to the origin' \
        if dropped else ''
    return Design.unchecked(RULE, tuple(coeffs[:nq]), tuple(coeffs[nq:]), T0, setup.targets,
                            placed, note)


_NO_CONTROLLER = np.array([1.0, 1.0, 0.0, 1.0])     # q = (0,), r = (1,): no rate limit asked


def pole_placement(model: ArxModel, *, omega: float = DEFAULT_OMEGA, zeta: float = DEFAULT_ZETA,
                   resonance_zeta: Optional[float] = DEFAULT_RESONANCE_ZETA,
                   poles: Optional[Sequence[complex]] = None, structure: str = 'minimal',
                   nyquist_zero: bool = False, cond_max: float = DEFAULT_COND_MAX,
                   common_factor_tol: float = DEFAULT_COMMON_FACTOR_TOL) -> Design:
    """
    Return the pole-placement design (module docstring) for ``model``.

    Parameters and exceptions as :func:`reference_pole_placement`, which it calls where
    the compiled kernel does not apply or refuses.
    """
    targets = {'omega': omega, 'zeta': zeta, 'resonance_zeta': resonance_zeta, 'poles': poles,
               'structure': structure, 'nyquist_zero': nyquist_zero, 'cond_max': cond_max,
               'common_factor_tol': common_factor_tol}
    setup = kernel_setup(model.na, model.nb, model.d, model.T0, targets)
    if setup is not None:
        w, out = ck.scratch(), np.zeros(ck.OUT_SIZE)
        T0 = float(model.T0)
        if ck.analyse(model.theta.copy(), model.na, model.nb, model.d, T0, w) and \
                ck.pole_place(w, setup.cfg, _NO_CONTROLLER, out) == ck.DESIGN_OK:
            return kernel_design(setup, T0, out)
    return reference_pole_placement(model, **targets)


def reference_pole_placement(model: ArxModel, *, omega: float = DEFAULT_OMEGA,
                             zeta: float = DEFAULT_ZETA,
                             resonance_zeta: Optional[float] = DEFAULT_RESONANCE_ZETA,
                             poles: Optional[Sequence[complex]] = None,
                             structure: str = 'minimal', nyquist_zero: bool = False,
                             cond_max: float = DEFAULT_COND_MAX,
                             common_factor_tol: float = DEFAULT_COMMON_FACTOR_TOL) -> Design:
    """
    Return the pole-placement design (module docstring) for ``model``: numpy and LAPACK.

    Parameters
    ----------
    model : ArxModel
        Identified model.
    omega, zeta : float
        Dominant pair [rad/s] and its damping (> 0).
    resonance_zeta : float or None
        Damping given to the fast lightly damped open-loop pairs (None: put them at the
        origin like the rest).
    poles : sequence of complex, optional
        Explicit placed poles instead of ``omega``, ``zeta``, ``resonance_zeta``.
    structure : str
        ``'minimal'`` or ``'pid'``.
    nyquist_zero : bool
        Fix the factor ``1 + z^-1`` in ``Q`` (minimal structure only).
    cond_max : float
        Largest accepted condition number of the column-scaled Sylvester matrix.
    common_factor_tol : float
        Smallest accepted z-plane distance between a root of ``A (1 - z^-1)`` and a zero.

    Raises
    ------
    DesignRejected
        For a near common factor or an ill-conditioned system.
    ValueError
        For invalid targets, or more explicit poles than the structure can place.

    """
    omega, zeta, resonance_zeta, cond_max, common_factor_tol = _checked_targets(
        omega, zeta, resonance_zeta, structure, nyquist_zero, cond_max, common_factor_tol)
    targets = {'omega': omega, 'zeta': zeta, 'resonance_zeta': resonance_zeta,
               'structure': structure, 'nyquist_zero': nyquist_zero}

    dist = model.common_factor_distance(include_integrator=True)
    if dist < common_factor_tol:
        raise DesignRejected(RULE, f'A(1 - z^-1) and B nearly share a root (distance '
                                   f'{dist:.3g} < {common_factor_tol:.3g})')

    na, nb, d = model.na, model.nb, model.d
    fixed = 1 if nyquist_zero else 0
    n_min = na + nb + d + fixed
    nr_min, nq_min = nb + d - 1 + fixed, na
    pid_is_minimal = nr_min <= 1 and nq_min <= 2
    if structure == 'pid' and not pid_is_minimal:
        n_place = 4
        n = max(na + 2, nb + d + 2)
    else:
        n_place = n = n_min

    if poles is not None:
        p = _check_poles(poles)
        if p.size > n_place:
            raise ValueError(f'{p.size} poles given, the {structure} structure places '
                             f'{n_place} for na={na}, nb={nb}, d={d}')
        placed = p.tolist()
        dpoly = _poly_of_roots(p)
        targets['poles'] = tuple(complex(v) for v in p)
        note = ''
    else:
        polys, roots = desired_poles(model, omega=omega, zeta=zeta,
                                     resonance_zeta=resonance_zeta)
        dpoly = polys[0]
        placed = roots[0].tolist()
        dropped = 0
        for pp, rr in zip(polys[1:], roots[1:]):
            if dpoly.size - 1 + 2 <= n_place:
                dpoly = np.convolve(dpoly, pp)
                placed += rr.tolist()
            else:
                dropped += 1
        note = f'{dropped} resonance pair(s) did not fit and went to the origin' if dropped else ''
    placed += [0j] * (n_place - len(placed))

    ad = model.a_delta
    bd = np.convolve(model.bd, _SUM) if nyquist_zero else model.bd
    rhs = _rows(dpoly, n) - _rows(ad, n)
    if n_place == n:                     # exact: R~ of degree nb + d - 1, Q of degree na
        nr, nq = nr_min, nq_min
        dest, src, ncols = _exact_pattern(ad.size, bd.size, nr, nq, n)
        M = np.zeros((n, ncols))
        M.flat[dest] = np.concatenate((ad, bd))[src]
        x = _solve(M, rhs, cond_max)
        pid = structure == 'pid'
        r = _monic(x[:nr], 2 if pid else 0)
        q = np.convolve(x[nr:], _SUM) if nyquist_zero else x[nr:]
        if pid and q.size < 3:
            q = np.concatenate([q, np.zeros(3 - q.size)])
        all_poles = placed
    else:                                # PID on a higher-order model: 4 placed, rest free
        nf = n - 4
        blocks = ([(ad, 1, 1)] + [(bd, i, 1) for i in range(3)]
                  + [(dpoly, j, -1) for j in range(1, nf + 1)])
        x = _solve(_sylvester(blocks, n), rhs, cond_max)
        r = _monic(x[:1], 2)
        q = x[1:4]
        free = poly_roots(_monic(x[4:], 0))
        all_poles = placed + free.tolist()
        note = (f'PID structure on na={na}, nb={nb}, d={d}: 4 poles placed, {nf} free at '
                + ', '.join(f'{v:.4g}' for v in free))
    # q, r finite (checked in _solve), r monic, T0 validated with the model: skip the checks
    return Design.unchecked(RULE, tuple(q.tolist()), tuple(r.tolist()), float(model.T0),
                            targets, tuple(all_poles), note)
