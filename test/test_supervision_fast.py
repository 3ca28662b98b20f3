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
The compiled supervision cycle against the reference implementation (tuning.md, cost).

:mod:`servo_ident.control.cycle_kernels` computes the supervisor's per-cycle numbers in
compiled loops. The oracle is the numpy/LAPACK path: ``Supervisor(..., compiled=False)``,
:func:`reference_pole_placement`, :func:`spectral_radius` (``dgeev`` on the companion
matrix) and ``numpy.roots``. Decisions and reasons must be identical, gains and radii equal to
1e-9 relative.
"""

from collections import Counter
from dataclasses import fields
import math
import re

import numpy as np
import pytest

from servo_ident.control import cycle_kernels as ck
from servo_ident.control import supervision
from servo_ident.control.closed_loop import characteristic_polynomial, jury_stable, spectral_radius
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.pole_placement import pole_placement, reference_pole_placement
from servo_ident.control.supervision import Decision, Health, Supervisor, SupervisorConfig
from servo_ident.estimation.regressor import ArxStructure

T0 = 1e-3
RTOL = 1e-9
HEALTHY = Health(excitation=1.0, trace_p=10.0)
SICK = Health(excitation=1.0, trace_p=10.0, error_trend=10.0)

pytestmark = pytest.mark.skipif(not supervision.HAVE_NUMBA, reason='needs numba')


def random_poles(rng, n):
    """Return ``n`` open-loop poles: integrators, real poles, pairs, stable or not."""
    poles = []
    while len(poles) < n:
        kind = rng.integers(4)
        if kind == 0 and 1.0 not in poles:  # (simc divides by A~(1): no double integrator)
            poles.append(1.0 + rng.choice([0.0, rng.normal(0.0, 1e-3)]))
        elif kind == 1 or len(poles) == n - 1:
            poles.append(rng.uniform(-0.5, 1.05))
        else:
            p = rng.uniform(0.3, 1.03) * np.exp(1j * rng.uniform(0.01, 1.2))
            poles += [p, np.conj(p)]
    return poles


def random_theta(rng, na, nb):
    """Return ``theta`` of a random ARX model (zeros inside or outside the unit circle)."""
    a = np.real(np.poly(random_poles(rng, na)))
    zeros = rng.uniform(-1.5, 1.5, nb - 1)
    b = np.real(np.poly(zeros)) * rng.choice([1, 1, 1, -1]) * 10 ** rng.uniform(-4, -1)
    return np.r_[a[1:], b]


def random_config(rng):
    """Return a random supervisor configuration: rule, targets and policy."""
    kind = rng.random()
    if kind < 0.85:
        rule = 'pole_placement'
        targets = {'omega': 10 ** rng.uniform(1.0, 2.7), 'zeta': rng.uniform(0.5, 1.3),
                   'resonance_zeta': rng.choice([None, rng.uniform(0.1, 0.5)]),
                   'structure': rng.choice(['minimal', 'minimal', 'pid'])}
        if rng.random() < 0.1:
            targets['cond_max'] = 1e4
    elif kind < 0.9:
        rule, targets = 'dahlin', {'time_constant': 0.05}
    elif kind < 0.95:
        rule, targets = 'simc', {}
    else:
        rule, targets = 'ziegler_nichols', {}
    return SupervisorConfig(rule=rule, targets=targets, radius=rng.uniform(0.95, 0.999),
                            trust_cycles=2,
                            max_rel_change=rng.choice([math.inf, 0.05, 0.3]),
                            gain_sign=rng.choice([None, 1]))


def close(a: float, b: float, rtol: float = RTOL) -> bool:
    """Return True for equal floats within ``rtol`` (nan == nan, inf == inf)."""
    if math.isnan(a) or math.isnan(b) or math.isinf(a) or math.isinf(b):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return abs(a - b) <= rtol * max(abs(a), abs(b))


def same_design(fast: Design, ref: Design) -> None:
    assert (fast.rule, len(fast.q), len(fast.r), fast.T0) == \
        (ref.rule, len(ref.q), len(ref.r), ref.T0)
    assert dict(fast.targets) == dict(ref.targets) and fast.note == ref.note
    for f, r in ((fast.q, ref.q), (fast.r, ref.r)):
        assert np.linalg.norm(np.subtract(f, r)) <= RTOL * np.linalg.norm(r), (f, r)
    assert len(fast.poles) == len(ref.poles)
    assert np.allclose(fast.poles, ref.poles, rtol=0, atol=RTOL)


def radius_tolerance(structure: ArxStructure, theta, design: Design) -> float:
    """
    Return the tolerance of a closed-loop radius: 1e-9, or wider for an ill-conditioned root.

    Relative error of the largest root expected from rounding alone: ``kappa eps`` with
    ``kappa = sum |p_i| |z|^(n-i) / (|z| |p'(z)|)`` (a clustered root has a large kappa; both
    implementations are then only as good as the conditioning allows).
    """
    model = ArxModel(theta, structure.na, structure.nb, structure.d, T0)
    p = np.trim_zeros(characteristic_polynomial(model, design.q, design.r), 'b')
    roots = np.roots(p)
    if roots.size == 0:
        return RTOL
    z = roots[np.argmax(np.abs(roots))]
    n = p.size - 1
    dp = np.polyval(np.polyder(p), z)
    scale = np.sum(np.abs(p) * np.abs(z) ** np.arange(n, -1, -1))
    kappa = scale / max(abs(z) * abs(dp), 1e-300)
    return max(RTOL, min(1e-2, 1e3 * kappa * np.finfo(float).eps))


def masked(reason: str) -> str:
    """Return the reason with every digit replaced by #: for numbers of a loose radius."""
    return re.sub(r'[0-9]', '#', reason)


def same_decision(fast, ref, structure=None, theta=None) -> bool:
    """
    Assert that the decisions agree; return False when they legitimately part.

    They part only where the radius of an ill-conditioned closed loop (tolerance wider than
    1e-9) is within its tolerance of the configured radius.
    """
    for d in (fast, ref):                 # every field set (_decide fills __dict__ at once)
        assert set(vars(d)) == {f.name for f in fields(Decision)} and d == Decision(**vars(d))
    tol = RTOL
    if theta is not None and (not close(fast.radius, ref.radius) or fast.reason != ref.reason):
        designs = [d.design for d in (fast, ref)] + [d.candidate for d in (fast, ref)
                                                     if d.candidate is not None]
        tol = max(radius_tolerance(structure, theta, d) for d in designs)
    assert tol > RTOL or close(fast.radius, ref.radius), (fast.radius, ref.radius)
    assert close(fast.radius, ref.radius, tol), (fast.radius, ref.radius, tol)
    if (fast.source, fast.accepted) != (ref.source, ref.accepted):
        assert tol > RTOL, (fast, ref)
        return False
    assert (fast.source, fast.accepted, fast.trusted, fast.integrating) == \
        (ref.source, ref.accepted, ref.trusted, ref.integrating)
    if tol == RTOL:
        assert fast.reason == ref.reason
    else:
        assert masked(fast.reason) == masked(ref.reason)
    assert close(fast.step_fraction, ref.step_fraction)
    same_design(fast.design, ref.design)
    assert (fast.candidate is None) == (ref.candidate is None)
    if ref.candidate is not None:
        same_design(fast.candidate, ref.candidate)
    return True


def test_compiled_supervisor_decides_as_the_reference_on_random_models(monkeypatch):
    compiled_designs = Counter()
    original = supervision.kernel_design

    def counting(*args):
        compiled_designs['n'] += 1
        return original(*args)
    monkeypatch.setattr(supervision, 'kernel_design', counting)
    rng = np.random.default_rng(20261217)
    reasons = Counter()
    n_models = parted = loose = 0
    while n_models < 2000:
        na = int(rng.integers(2, 4))
        nb = int(rng.choice([na, na, 1, 2]))
        d = int(rng.choice([0, 0, 1]))
        structure = ArxStructure(na, nb, d)
        config = random_config(rng)
        safe = Design.from_gains(10 ** rng.uniform(-1, 1.5), 0.0, 0.0, T0, rule='safe')
        fast = Supervisor(structure, T0, safe, config)
        ref = Supervisor(structure, T0, safe, config, compiled=False)
        assert fast.compiled and not ref.compiled
        theta = random_theta(rng, na, nb)
        other = random_theta(rng, na, nb)
        near = theta * (1.0 + 1e-3 * rng.standard_normal(theta.size))
        steps = [(theta, HEALTHY), (theta, HEALTHY), (near, HEALTHY), (near, SICK),
                 (other, HEALTHY), (None, HEALTHY), (near, HEALTHY), (theta, HEALTHY)]
        for th, health in steps:
            d_fast = fast.step(th, health)
            d_ref = ref.step(th, health)
            if not same_decision(d_fast, d_ref, structure, th):
                parted += 1
                break
            loose += d_fast.reason != d_ref.reason or not close(d_fast.radius, d_ref.radius)
            reasons[masked(d_ref.reason)] += 1
        n_models += 1
    # every path of the supervisor was taken, most designs by the kernel
    seen = ' | '.join(reasons)
    for part in ('accepted', 'accepted: rate-limited', 'accepted: full step',
                 'rejected: pole_placement: Sylvester', 'rejected: pole_placement candidate',
                 'rejected: estimator', 'rejected: no model',
                 'rejected: zero steady', 'rejected: sign flip', 'safe gains: model no',
                 'falling back to the safe gains', 'rejected: common factor'):
        assert part in seen, (part, reasons)
    assert sum(v for k, v in reasons.items() if k.startswith('accepted')) > 3000
    assert compiled_designs['n'] > 5000
    # ill-conditioned closed loops (clustered roots near z = 1) are rare in this sample
    assert parted <= 20 and loose <= 200, (parted, loose)


def test_pole_placement_kernel_equals_the_reference():
    rng = np.random.default_rng(7)
    n_compared = dropped = 0
    for _ in range(2000):
        na = int(rng.integers(1, 4))
        nb = int(rng.integers(1, 4))
        d = int(rng.integers(0, 3))
        model = ArxModel(random_theta(rng, na, nb), na, nb, d, T0)
        targets = {'omega': 10 ** rng.uniform(1.0, 2.7), 'zeta': rng.uniform(0.5, 1.3),
                   'resonance_zeta': rng.choice([None, rng.uniform(0.1, 0.5)]),
                   'structure': rng.choice(['minimal', 'pid'])}
        try:
            ref = reference_pole_placement(model, **targets)
        except DesignRejected as exc:
            with pytest.raises(DesignRejected, match=exc.reason.split('(')[0]):
                pole_placement(model, **targets)
            continue
        same_design(pole_placement(model, **targets), ref)
        n_compared += 1
        dropped += bool(ref.note.startswith('1 resonance'))
    assert n_compared > 1500 and dropped > 10


def test_model_analysis_equals_arx_model():
    rng = np.random.default_rng(11)
    w = ck.scratch()
    pairs = 0
    for _ in range(3000):
        na, nb, d = (int(v) for v in rng.integers([1, 1, 0], [4, 4, 5]))
        theta = random_theta(rng, na, nb)
        model = ArxModel(theta, na, nb, d, T0)
        assert ck.analyse(theta, na, nb, d, T0, w) == 1
        assert w[ck.W_B1] == model.b_at_one
        assert w[ck.W_SCALE] == sum(map(abs, model.b.tolist()))
        assert w[ck.W_MEASURE] == model.integrating_measure
        for got, want in ((w[ck.W_DIST], model.common_factor_distance()),
                          (w[ck.W_DIST1], model.common_factor_distance(True))):
            assert close(got, want, 1e-8), (got, want, model.poles, model.zeros)
        assert_pairs = model.pole_pairs()
        assert w[ck.W_NPAIR] == len(assert_pairs)
        if assert_pairs:
            pairs += 1
            omega, zeta = assert_pairs[0]
            assert close(w[ck.W_OMEGA], omega, 1e-8) and abs(w[ck.W_ZETA] - zeta) < 1e-9
    assert pairs > 500
    theta = np.array([-2.0, math.nan, 1.0])
    assert ck.analyse(theta, 2, 1, 0, T0, w) == 0


def random_polynomial(rng, near_circle: bool) -> np.ndarray:
    """Return a real polynomial of degree 1 to 10; ``near_circle``: its largest root there."""
    n = int(rng.integers(1, 11))
    roots = []
    while len(roots) < n:
        modulus = rng.uniform(0.0, 1.3)
        if n - len(roots) >= 2 and rng.random() < 0.6:
            p = modulus * np.exp(1j * rng.uniform(0.0, np.pi))
            roots += [p, np.conj(p)]
        else:
            roots.append(modulus * rng.choice([-1.0, 1.0]))
    if near_circle:
        k = int(np.argmax(np.abs(roots)))
        scale = (1.0 + rng.choice([-1, 1]) * 10 ** rng.uniform(-8, -3)) / abs(roots[k])
        roots = [r * scale for r in roots]
    return np.real(np.poly(roots)) * rng.uniform(0.5, 2.0)


def test_schur_cohn_classification_and_radius_equal_numpy_roots():
    rng = np.random.default_rng(3)
    w = ck.scratch()
    compared = near = 0
    for i in range(6000):
        near_circle = i % 2 == 1
        poly = random_polynomial(rng, near_circle)
        roots = np.roots(poly)
        radius = float(np.max(np.abs(roots))) if roots.size else 0.0
        for r in (1.0, 0.97):
            if abs(radius - r) > 1e-9 * r:
                assert ck.schur_cohn_stable(poly, r, w) is (radius < r), (poly, r, radius)
                assert jury_stable(poly, r) is (radius < r)
                compared += 1
                near += near_circle and r == 1.0 and abs(radius - r) < 1e-4
        # the radius itself, where the largest root is well conditioned (not a near-multiple
        # root: there numpy.roots is off by sqrt(eps) itself)
        top = roots[np.abs(roots) > radius * (1 - 1e-6)] if roots.size else roots
        gap = np.min(np.abs(roots[:, None] - roots[None, :]) + np.eye(roots.size) * 9, axis=1) \
            if roots.size > 1 else np.ones(1)
        if roots.size and np.min(gap[np.abs(roots) > radius * (1 - 1e-6)]) > 1e-3:
            got = ck.max_root_modulus(poly, w, 0.0)
            assert close(got, radius), (poly, got, radius, top)
            assert close(ck.max_root_modulus(poly, w, radius * (1 + 3e-8)), radius)
    assert compared > 11000 and near > 1000
    assert ck.schur_cohn_stable(np.array([1.0, -0.5, 0.0, 0.0]), 1.0, w)
    assert not ck.schur_cohn_stable(np.array([0.0, 1.0]), 1.0, w)
    assert not ck.schur_cohn_stable(np.array([1.0, -1.0]), 1.0, w)
    assert not ck.schur_cohn_stable(np.array([1.0, math.nan]), 1.0, w)
    assert ck.max_root_modulus(np.array([2.0, 0.0, 0.0]), w, 0.0) == 0.0
    assert ck.max_root_modulus(np.array([1.0, math.inf]), w, 0.0) == math.inf


def test_closed_loop_radius_equals_spectral_radius():
    rng = np.random.default_rng(13)
    w = ck.scratch()
    for _ in range(2000):
        na, nb, d = (int(v) for v in rng.integers([1, 1, 0], [4, 4, 5]))
        theta = random_theta(rng, na, nb)
        model = ArxModel(theta, na, nb, d, T0)
        ck.analyse(theta, na, nb, d, T0, w)
        nq, nr = int(rng.integers(1, 6)), int(rng.integers(1, 4))
        q = rng.standard_normal(nq) * 10 ** rng.uniform(-1, 3)
        if rng.random() < 0.2 and nq > 1:
            q[-1] -= q.sum()                  # Q(1) = 0: the velocity P / PD cancellation
        r = np.r_[1.0, rng.uniform(-0.9, 0.9, nr - 1)]
        design = Design('manual', tuple(q), tuple(r), T0)
        want = spectral_radius(model, design)
        got = ck.radius(w, na, nb, d, np.r_[nq, nr, q, r], 0.0)
        p = np.roots(characteristic_polynomial(model, q, r))
        gap = np.min(np.abs(p[:, None] - p[None, :]) + np.eye(p.size) * 9) if p.size > 1 else 1
        if gap > 1e-4:
            assert close(got, want), (got, want)


def test_any_form_of_theta_decides_as_the_reference():
    rng = np.random.default_rng(17)
    structure = ArxStructure(3, 3, 0)
    config = SupervisorConfig(trust_cycles=1, max_rel_change=0.05)
    safe = Design.from_gains(2.0, 0.0, 0.0, T0, rule='safe')
    theta = random_theta(rng, 3, 3)
    wide = np.zeros(12)
    wide[::2] = theta
    frozen = theta.copy()
    frozen.setflags(write=False)
    forms = [theta.tolist(), frozen, wide[::2], theta.astype(np.float32), theta[None, :],
             [1.0, 2.0], np.r_[theta[:-1], math.nan], 'abc', theta]
    fast = Supervisor(structure, T0, safe, config)
    ref = Supervisor(structure, T0, safe, config, compiled=False)
    for form in forms:
        same_decision(fast.step(form, HEALTHY), ref.step(form, HEALTHY))
    assert fast.last_decision.reason == ref.last_decision.reason
