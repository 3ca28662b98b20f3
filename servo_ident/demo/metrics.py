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

"""The demo's figures of merit: tracking, saturation, cost, and the summary.json content."""

import math
from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np

from servo_ident.demo.record import parsed, Trace
from servo_ident.demo.scenarios import SCENARIO_TEXT, SOURCE_NAMES


# ------------------------------------------------------------------------ evaluation
def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def metrics(trace: Trace, change_time: float, duration: float,
            settle: Optional[float] = None) -> Dict[str, Any]:
    """
    Return the tracking figures of one run.

    ``tracking_rms_before`` over ``[settle, change_time)`` (``settle`` defaults to half the
    nominal phase, which leaves the MIAC's start-up on safe gains out; the same window for
    both runs); ``tracking_rms_after`` and ``max_abs_error_after`` over ``[change_time,
    duration)`` including the re-adaptation; ``tracking_rms_after_settled`` over the second
    half of it; ``saturation_fraction`` over the whole run.
    """
    t = trace.column('time')
    e = trace.column('error')
    tc = change_time if math.isfinite(change_time) else duration / 2.0
    settle = tc / 2.0 if settle is None else settle
    before = (t >= settle) & (t < tc)
    after = t >= tc
    settled = t >= tc + (duration - tc) / 2.0
    tail = t >= duration - 0.1 * duration
    kp, ki, kd = (trace.column(c) for c in ('kp', 'ki', 'kd'))
    out = {
        'tracking_rms_before': _rms(e[before]),
        'tracking_rms_after': _rms(e[after]),
        'tracking_rms_after_settled': _rms(e[settled]),
        'max_abs_error_after': float(np.max(np.abs(e[after]))) if after.any() else math.nan,
        'max_abs_error_after_start': (float(np.max(np.abs(e[t >= settle])))
                                      if (t >= settle).any() else math.nan),
        'tracking_rms_last_10_percent': _rms(e[tail]),
        'saturation_fraction': float(np.mean(trace.column('saturated'))) if len(t) else 0.0,
        'samples': int(len(t)),
        'gains_final': [float(kp[-1]), float(ki[-1]), float(kd[-1])] if len(t) else [],
        'source_fraction': {name: float(np.mean(trace.column('source') == code))
                            for code, name in enumerate(SOURCE_NAMES)
                            if np.any(trace.column('source') == code)},
    }
    status = trace.status
    for key in ('accepted_cycles', 'rejected_cycles', 'unstable_applied_cycles',
                'outside_radius_cycles', 'max_radius_applied', 'last_decision',
                'last_rejection'):
        if key in status:
            out[key] = parsed(status[key])
    out['rejections'] = {k[len('rejections: '):]: parsed(v) for k, v in status.items()
                         if k.startswith('rejections: ')}
    return out


#: Gains are judged this long after the start and after the change (the adaptation's start).
GAIN_SETTLE = 2.0
#: Sliding window of the settling test [s] and its tolerance over the settled RMS.
SETTLE_WINDOW, SETTLE_TOLERANCE = 1.0, 1.2


def coefficient_of_variation(x: np.ndarray) -> float:
    """Return std / mean of ``x`` (nan when empty)."""
    return float(np.std(x) / np.mean(x)) if len(x) else math.nan


def gain_windows(change_time: float, duration: float) -> Dict[str, tuple]:
    """
    Return the windows ``[t0, t1)`` [s] of the gain figures: ``before`` and ``after``.

    ``[GAIN_SETTLE, change)`` and ``[change + GAIN_SETTLE, duration)``; without a finite
    change time, the change is taken at half the run.
    """
    tc = change_time if math.isfinite(change_time) else duration / 2.0
    return {'before': (GAIN_SETTLE, tc), 'after': (tc + GAIN_SETTLE, duration)}


def gain_smoothness(trace: Trace, change_time: float, duration: float) -> Dict[str, Any]:
    """
    Return how steady the adapted gains are and how fast the tracking settles after a change.

    ``kp_cv_before`` / ``kp_cv_after``: std / mean of the recorded ``kp`` over ``[2 s,
    change)`` and ``[change + 2 s, end)`` (:data:`GAIN_SETTLE`); ``kp_step_rms_*``: the RMS of
    the relative cycle-to-cycle change ``diff(kp) / kp`` over the same windows.
    ``settle_time_after``: the time after the change from which the RMS of the error over
    the centred window of :data:`SETTLE_WINDOW` seconds stays within
    :data:`SETTLE_TOLERANCE` times the settled RMS, the RMS over ``[change + 2 s, end)``
    (0: it never left; nan without a change or samples).
    """
    t = trace.column('time')
    kp = trace.column('kp')
    e = trace.column('error')
    windows = gain_windows(change_time, duration)
    tc = windows['before'][1]
    before = (t >= windows['before'][0]) & (t < tc)
    after = t >= windows['after'][0]
    rel = np.diff(kp) / kp[:-1] if len(kp) > 1 else np.empty(0)
    out = {'kp_cv_before': coefficient_of_variation(kp[before]),
           'kp_cv_after': coefficient_of_variation(kp[after]),
           'kp_step_rms_before': _rms(rel[before[1:]]),
           'kp_step_rms_after': _rms(rel[after[1:]]),
           'settle_time_after': math.nan,
           'settle_definition': f'first time after the change from which the RMS error over '
                                f'the centred {SETTLE_WINDOW:g} s window stays within '
                                f'{SETTLE_TOLERANCE:g}x its RMS over [change + '
                                f'{GAIN_SETTLE:g} s, end)'}
    if not after.any() or len(t) < 2:
        return out
    settled = _rms(e[after])
    half = int(round(SETTLE_WINDOW / 2.0 / (t[1] - t[0])))
    c = np.concatenate(([0.0], np.cumsum(np.square(e))))
    centre = np.arange(half, len(e) - half)        # windows [i - half, i + half) inside
    windowed = np.sqrt((c[centre + half] - c[centre - half]) / (2 * half))
    late = t[centre] >= tc
    outside = np.flatnonzero(late & (windowed > SETTLE_TOLERANCE * settled))
    out['settle_time_after'] = (float(t[centre[outside[-1]]] + (t[1] - t[0]) - tc)
                                if len(outside) else 0.0)
    return out


def summarise(miac: Trace, fixed: Trace, *, change_time: float, duration: float,
              scenario: str, change: Mapping[str, float], theta_nominal: Sequence[float],
              reference_amplitude: float) -> Dict[str, Any]:
    """Return the summary.json content: both runs' figures, ratios and the acceptance."""
    m = metrics(miac, change_time, duration)
    f = metrics(fixed, change_time, duration)
    ratio_before = m['tracking_rms_before'] / f['tracking_rms_before']
    ratio_after = f['tracking_rms_after'] / m['tracking_rms_after']
    bound = 0.5 * abs(reference_amplitude)
    stable = bool(m['max_abs_error_after_start'] < bound
                  and m['tracking_rms_last_10_percent'] < 5.0 * m['tracking_rms_before'])
    unstable_applied = int(m.get('unstable_applied_cycles', 0) or 0)
    final_theta = miac.theta[-1].tolist() if len(miac.theta) else []
    return {
        'scenario': {'name': scenario, 'description': SCENARIO_TEXT.get(scenario, ''),
                     'change': dict(change), 'change_time': change_time,
                     'duration': duration},
        'miac': m,
        'fixed': f,
        'ratio_before_miac_over_fixed': ratio_before,
        'ratio_after_fixed_over_miac': ratio_after,
        'acceptance': {
            'stable_throughout': stable,
            'stable_definition': f'|e| < {bound:g} m after the start-up and the RMS of the '
                                 'last 10 % below 5x the nominal RMS',
            'no_unstable_gains_applied': unstable_applied == 0,
            'before_within_10_percent': bool(ratio_before <= 1.1),
            'after_at_most_half_of_fixed': bool(ratio_after >= 2.0),
        },
        'identified_theta': {'labels': miac.theta_labels,
                             'nominal': [float(v) for v in theta_nominal],
                             'final': final_theta},
        'gains_final': {'miac': m['gains_final'], 'fixed': f['gains_final']},
    }


def oracle_ratios(miac: Mapping[str, Any], fixed: Mapping[str, Any],
                  oracle: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return MIAC/oracle and fixed/oracle tracking RMS before and after the change.

    ``miac``, ``fixed``, ``oracle``: :func:`metrics` of the runs; the goal is MIAC/oracle
    <= 1.1 in both phases (``acceptance_oracle``).
    """
    ratios = {f'{name}_{phase}': run[f'tracking_rms_{phase}'] / oracle[f'tracking_rms_{phase}']
              for name, run in (('miac', miac), ('fixed', fixed))
              for phase in ('before', 'after')}
    return {'ratios_over_oracle': ratios,
            'acceptance_oracle': {
                'miac_within_10_percent_before': bool(ratios['miac_before'] <= 1.1),
                'miac_within_10_percent_after': bool(ratios['miac_after'] <= 1.1)}}


def timing(trace: Trace) -> Dict[str, Any]:
    """
    Return the wall-time figures of one run: loop rate and per-cycle cost.

    They depend on the machine and its load, so they go to ``timing.json``, apart from the
    deterministic ``summary.json``.
    """
    cost = trace.column('cost_us')
    have = len(cost) > 0
    return {'loop_rate_hz': trace.loop_rate, 'wall_s': trace.wall,
            'cost_median_us': float(np.median(cost)) if have else math.nan,
            'cost_p99_us': float(np.percentile(cost, 99)) if have else math.nan,
            'cost_max_us': float(np.max(cost)) if have else math.nan,
            'plant': dict(trace.extra.get('plant', {}))}
