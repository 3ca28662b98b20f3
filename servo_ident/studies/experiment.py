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
Shared pieces of the studies: open-loop PRBS runs of the stand and recursive runs.

The stand is driven open loop (docs/plant.md, excitation) by a PRBS command; the recorded
pair is ``(applied_command_k, position_k)``, the identifier's pairing (the reading at
``t_k`` does not depend on the command held from ``t_k``).
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Dict, Mapping, Optional, Sequence

import numpy as np

from servo_ident.estimation.methods import make_estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.plant.params import PlantParams
from servo_ident.plant.stand import TestStand
from servo_ident.signals import Prbs

REPO = Path(__file__).resolve().parents[2]
DATA_NAME = Path('shared') / 'data' / 'hydraulic_actuator.csv'


def shared_data_path() -> Path:
    """Return the measured record, ``shared/data`` beside the checkout (or one level up)."""
    for base in (REPO.parent, REPO.parent.parent):
        if (base / DATA_NAME).exists():
            return base / DATA_NAME
    raise FileNotFoundError(f'{DATA_NAME} not found beside the checkout {REPO}')


def load_hydraulic() -> tuple:
    """Return ``(u, p)`` of the measured hydraulic actuator record (1024 samples)."""
    table = np.loadtxt(shared_data_path(), delimiter=',', skiprows=1)
    return table[:, 1].copy(), table[:, 2].copy()


@dataclass(frozen=True)
class Record:
    """An open-loop record of the stand: command, measured and true position."""

    u: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    T0: float


def prbs_record(n: int, *, amplitude: float = 0.05, clock: float = 0.005, seed: int = 1,
                params: Optional[PlantParams] = None,
                changes: Optional[Mapping[int, Mapping[str, float]]] = None,
                amplitude_at: Optional[Sequence[tuple]] = None) -> Record:
    """
    Return ``n`` samples of the stand under a PRBS command ``+-amplitude``, bit ``clock`` s.

    ``changes`` maps a sample index to ``TestStand.set_params`` keyword changes applied
    before that sample (the parameter jump); ``amplitude_at`` is a list of ``(k, amp)``
    from which sample on the amplitude is ``amp`` (weak-excitation segments). ``seed``
    seeds both the sensor noise and the PRBS phase.
    """
    params = PlantParams() if params is None else params
    stand = TestStand(params, seed=seed)
    T0 = params.sample_time
    cmd = Prbs(amplitude=1.0, clock=clock, order=11, seed=seed).value(np.arange(n) * T0)
    amp = np.full(n, float(amplitude))
    for k, a in amplitude_at or ():
        amp[int(k):] = a
    cmd = cmd * amp
    changes = dict(changes or {})
    u, y, yt = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        if k in changes:
            stand.set_params(**changes[k])
        m = stand.step(float(cmd[k]))
        u[k], y[k], yt[k] = m.applied_command, m.position, m.true_position
    return Record(u=u, y=y, y_true=yt, T0=T0)


@dataclass(frozen=True)
class Trajectory:
    """A recursive run: target index, estimates, factor and a-priori error per update."""

    k: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    error: np.ndarray
    n_bound: int
    xi: np.ndarray
    """``z' P z`` before each update (the information of the regressor, section 4)."""
    trace: np.ndarray
    """``trace(P)`` after each update (estimator wind-up shows as growth)."""


def run_recursive(method: str, options: Dict, structure: ArxStructure, u: np.ndarray,
                  y: np.ndarray, stop: Optional[int] = None) -> Trajectory:
    """Run ``make_estimator(method, structure, **options)`` over ``u[:stop], y[:stop]``."""
    est = make_estimator(method, structure, **options)
    stop = y.size if stop is None else stop
    ks, th, lam, err, xis, traces = [], [], [], [], [], []
    for k in range(stop):
        z = est.regressor()
        xi = float(z @ est.P @ z) if z is not None else math.nan
        r = est.update(u[k], y[k])
        if r is None:
            continue
        ks.append(k)
        th.append(r.theta)
        lam.append(r.lam)
        err.append(r.error)
        xis.append(xi)
        traces.append(est.trace)
    return Trajectory(k=np.array(ks), theta=np.array(th), lam=np.array(lam),
                      error=np.array(err), n_bound=est.n_bound, xi=np.array(xis),
                      trace=np.array(traces))


def settle_time(t: np.ndarray, value: np.ndarray, start: float, threshold: float) -> float:
    """
    Return the time from ``start`` after which ``value`` stays ``<= threshold`` to the end.

    ``inf`` when the last value is above the threshold (never settled within the run).
    """
    after = t >= start
    tt, vv = t[after], value[after]
    if tt.size == 0 or vv[-1] > threshold:
        return float('inf')
    above = np.nonzero(vv > threshold)[0]
    if above.size == 0:
        return 0.0
    return float(tt[min(above[-1] + 1, tt.size - 1)] - start)


def decimate(record: Record, factor: int) -> Record:
    """
    Return the record seen by an identifier running every ``factor`` samples.

    ``y`` (and ``y_true``) are the readings at every ``factor``-th sample; ``u`` is the mean
    of the commands held over the ``factor`` samples that follow each reading, which is the
    held command itself when the PRBS bit clock is a multiple of ``factor`` samples (an
    exact zero-order hold at ``factor * T0``). ``factor = 1`` returns the record unchanged.
    """
    f = int(factor)
    if f < 1:
        raise ValueError(f'decimation factor must be >= 1, got {factor!r}')
    if f == 1:
        return record
    n = record.y.size // f * f
    return Record(u=record.u[:n].reshape(-1, f).mean(axis=1), y=record.y[:n:f].copy(),
                  y_true=record.y_true[:n:f].copy(), T0=record.T0 * f)
