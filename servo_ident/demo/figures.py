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

"""The demo's PNG figures: tracking, command, gains and the paper's identification plots."""

import math
from pathlib import Path
from typing import List

import numpy as np

from servo_ident.demo.record import Trace
from servo_ident.demo.scenarios import SOURCE_NAMES


# ------------------------------------------------------------------------ figures
def _mark_change(ax, change_time: float) -> None:
    if math.isfinite(change_time):
        ax.axvline(change_time, color='0.3', linestyle=':', linewidth=1.2)


def _sliding_rms(t: np.ndarray, e: np.ndarray, window: float) -> np.ndarray:
    if len(t) < 2:
        return np.abs(e)
    n = max(int(round(window / np.median(np.diff(t)))), 1)
    c = np.cumsum(np.r_[0.0, np.square(e)])
    idx = np.arange(len(e)) + 1
    lo = np.maximum(idx - n, 0)
    return np.sqrt((c[idx] - c[lo]) / (idx - lo))


def _sample_time(times: np.ndarray) -> float:
    return float(np.median(np.diff(times))) if len(times) > 1 else 1e-3


def write_figures(miac: Trace, fixed: Trace, out_dir: Path, change_time: float,
                  title: str) -> List[Path]:
    """Write tracking, command, gains and identification PNGs; return their paths."""
    from matplotlib.figure import Figure

    from servo_ident.report import plot_errors, plot_lambda, plot_theta, Run

    paths = []
    runs = ((miac, 'MIAC', 'C0'), (fixed, 'fixed PID', 'C3'))

    fig = Figure(figsize=(12, 9), layout='constrained')
    ax_y, ax_e, ax_r = fig.subplots(3, 1, sharex=True)
    t = miac.column('time')
    ax_y.plot(t, 1e3 * miac.column('reference'), color='k', linewidth=1.0, label='reference')
    for tr, name, color in runs:
        ax_y.plot(tr.column('time'), 1e3 * tr.column('position'), color=color, linewidth=0.9,
                  label=f'position, {name}', alpha=0.85)
        ax_e.plot(tr.column('time'), 1e3 * tr.column('error'), color=color, linewidth=0.6,
                  label=name, alpha=0.8)
        ax_r.plot(tr.column('time'), 1e3 * _sliding_rms(tr.column('time'), tr.column('error'),
                                                        1.0),
                  color=color, linewidth=1.4, label=name)
    for ax in (ax_y, ax_e, ax_r):
        _mark_change(ax, change_time)
        ax.grid(True, alpha=0.3)
    ax_y.set_ylabel('position [mm]')
    ax_y.legend(loc='upper right', fontsize=9, ncol=3)
    ax_y.set_title('Position against the reference', fontsize=10, loc='left')
    settle = 0.5 * change_time if math.isfinite(change_time) else 1.0
    late = np.concatenate([np.abs(1e3 * tr.column('error')[tr.column('time') >= settle])
                           for tr, _, _ in runs])
    lim = float(np.percentile(late, 99.5)) if late.size else 1.0
    ax_e.set_ylim(-2 * lim, 2 * lim)
    ax_e.set_ylabel('error r - y [mm]')
    ax_e.legend(loc='upper right', fontsize=9)
    ax_e.set_title('Tracking error (start-up transient clipped)', fontsize=10, loc='left')
    ax_r.set_ylabel('RMS over 1 s [mm]')
    ax_r.set_xlabel('time [s]')
    ax_r.set_ylim(0, 1.5 * lim)
    ax_r.legend(loc='upper left', fontsize=9)
    ax_r.set_title('Sliding RMS of the tracking error (dotted: plant change)', fontsize=10,
                   loc='left')
    fig.suptitle(title, fontsize=11)
    paths.append(out_dir / 'tracking.png')
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(12, 4.5), layout='constrained')
    ax = fig.subplots()
    for tr, name, color in runs:
        ax.plot(tr.column('time'), tr.column('command'), color=color, linewidth=0.5,
                label=name, alpha=0.7)
    ax.axhline(1.0, color='k', linestyle='--', linewidth=0.8)
    ax.axhline(-1.0, color='k', linestyle='--', linewidth=0.8, label='valve limits')
    _mark_change(ax, change_time)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('valve command (1 = 10 V)')
    ax.set_title('Valve command, dither included', fontsize=10, loc='left')
    ax.legend(loc='upper right', fontsize=9)
    ax.grid(True, alpha=0.3)
    paths.append(out_dir / 'command.png')
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(12, 9), layout='constrained')
    axes = fig.subplots(5, 1, sharex=True, gridspec_kw={'height_ratios': (1, 1, 1, 1, 0.6)})
    for ax, col, unit in zip(axes[:3], ('kp', 'ki', 'kd'), ('1/m', '1/(m s)', 's/m')):
        values = []
        for tr, name, color in runs:
            ax.plot(tr.column('time'), tr.column(col), color=color, linewidth=1.0, label=name)
            values.append(tr.column(col)[tr.column('time') >= 1.0])
        late = np.concatenate(values)
        if late.size:      # the range after the first second: start-up spikes may leave it
            lo, hi = np.percentile(late, [0.2, 99.8])
            pad = 0.15 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(f'{col} [{unit}]')
        ax.grid(True, alpha=0.3)
        _mark_change(ax, change_time)
    axes[0].legend(loc='upper left', fontsize=9)
    axes[0].set_title('Gains in use: parallel gains of Q (the controller also has R~, see '
                      '/diagnostics); range of t >= 1 s, start-up spikes clipped', fontsize=10,
                      loc='left')
    ax = axes[3]
    for tr, name, color in runs:
        ax.plot(tr.column('time'), tr.column('radius'), color=color, linewidth=1.0,
                label=name)
    ax.axhline(1.0, color='k', linestyle='--', linewidth=0.8, label='unit circle')
    ax.legend(loc='upper left', fontsize=9, ncol=3)
    radius = np.concatenate([tr.column('radius') for tr, _, _ in runs])
    finite = radius[np.isfinite(radius)]
    if finite.size:
        ax.set_ylim(max(0.0, float(np.percentile(finite, 1)) - 0.01),
                    max(1.005, min(float(np.max(finite)) + 0.005, 1.05)))
    ax.set_ylabel('pole radius')
    ax.set_title('Largest closed-loop pole of the running gains, predicted with the newest '
                 'identified model of each run', fontsize=10, loc='left')
    ax.grid(True, alpha=0.3)
    _mark_change(ax, change_time)
    ax = axes[4]
    ax.plot(miac.column('time'), miac.column('source'), color='C0', linewidth=1.0,
            drawstyle='steps-post')
    ax.set_yticks(range(len(SOURCE_NAMES)), SOURCE_NAMES, fontsize=8)
    ax.set_ylim(-0.5, 2.5)
    ax.set_ylabel('MIAC')
    ax.set_xlabel('time [s]')
    ax.grid(True, alpha=0.3)
    _mark_change(ax, change_time)
    paths.append(out_dir / 'gains.png')
    fig.savefig(paths[-1], dpi=110)

    identified = [(tr, name) for tr, name, _ in runs if len(tr.theta) > 10]
    if identified:
        id_runs = []
        for tr, name in identified:
            times = tr.column('time')
            k = np.rint(times[np.clip(tr.theta_k, 0, len(times) - 1)] / _sample_time(times))
            id_runs.append(Run(f'identifier, {name} run', 'awrls', k.astype(int), tr.theta,
                               tr.lam, tr.error))
        k_change = (f', plant change at k = {int(round(change_time / _sample_time(t)))}'
                    if math.isfinite(change_time) else '')
        paths.append(plot_theta(id_runs, miac.theta_labels, out_dir / 'theta.png',
                                title=f'Parameter estimates theta-hat (AWRLS, ARX(3)) in '
                                      f'closed loop{k_change}'))
        paths.append(plot_lambda(id_runs, out_dir / 'lambda.png',
                                 title=f'Forgetting factor of each update{k_change}'))
        settle = int(round(0.5 * change_time / _sample_time(t))) if math.isfinite(
            change_time) else 500
        paths.append(plot_errors(id_runs, out_dir / 'errors.png', from_k=settle,
                                 title=f'A-priori prediction error and its autocorrelation'
                                       f'{k_change}'))
    return paths


# ------------------------------------------------------------------------ command line
