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

"""The demo's figures of the checks: model_fit.png, bode.png and step.png."""

from pathlib import Path
from typing import Any, Dict, List, Mapping

import numpy as np

from servo_ident.control.reduction import (arx_response, band_grid, DEFAULT_BAND,
                                           frequency_response)
from servo_ident.estimation.regressor import ArxStructure

PHASES = ('before', 'after')
RUN_COLORS = {'miac': 'C0', 'fixed': 'C3', 'oracle': 'C2'}


def _responses(fit: Mapping[str, Any], plants: Mapping[str, Any],
               references: Mapping[str, Mapping[str, np.ndarray]], structure: ArxStructure,
               T0: float, omega: np.ndarray) -> Dict[str, Dict[str, np.ndarray]]:
    """Return ``{phase: {curve: G(e^{j w T0})}}``: truth, identified and reference models."""
    out = {}
    for phase in PHASES:
        curves = {'linearised plant': frequency_response(plants[phase], T0, omega)}
        if fit.get(f'theta_{phase}') is not None:
            curves['identified (MIAC run, mean)'] = arx_response(fit[f'theta_{phase}'],
                                                                 structure, T0, omega)
        for name, thetas in references.items():
            curves[name] = arx_response(thetas[phase], structure, T0, omega)
        out[phase] = curves
    return out


def write_check_figures(out_dir: Path, fit: Mapping[str, Any], plants: Mapping[str, Any],
                        references: Mapping[str, Mapping[str, np.ndarray]],
                        structure: ArxStructure, T0: float,
                        steps: Mapping[str, tuple]) -> List[Path]:
    """Write model_fit.png, bode.png and step.png into ``out_dir``; return their paths."""
    from matplotlib.figure import Figure

    omega = band_grid()
    f = omega / (2.0 * np.pi)
    resp = _responses(fit, plants, references, structure, T0, omega)
    styles = {'linearised plant': ('k', '-'), 'identified (MIAC run, mean)': ('C0', '-'),
              'best ARX (floor)': ('C1', '--'), 'oracle model': ('C2', ':'),
              'batch LS, same samples': ('C4', '-.')}
    paths = []

    fig = Figure(figsize=(12, 6), layout='constrained')
    axes = fig.subplots(1, 2, sharey=True)
    for ax, phase in zip(axes, PHASES):
        g_true = resp[phase]['linearised plant']
        for name, g in resp[phase].items():
            if name == 'linearised plant':
                continue
            color, ls = styles.get(name, ('0.5', '-'))
            err = fit.get('model_error_' + phase) if name.startswith('identified') else None
            label = name if err is None else f'{name}: E = {err:.3f}'
            ax.semilogx(f, 100.0 * np.abs(g / g_true - 1.0), color=color, linestyle=ls,
                        label=label)
        ax.set_title(f'{phase} the change: |G_id / G_true - 1|', fontsize=10, loc='left')
        ax.set_xlabel('frequency [Hz]')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel('relative error [%]')
    fig.suptitle('Identified model against the linearised plant (E: RMS over 0.1-20 Hz)')
    paths.append(out_dir / 'model_fit.png')
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(12, 7), layout='constrained')
    axes = fig.subplots(2, 2, sharex=True)
    omega = band_grid((DEFAULT_BAND[0], 0.45 / T0), 400)     # up to 0.9 Nyquist
    f = omega / (2.0 * np.pi)
    resp = _responses(fit, plants, references, structure, T0, omega)
    for col, phase in enumerate(PHASES):
        for ax in axes[:, col]:
            ax.axvspan(DEFAULT_BAND[1], f[-1], color='0.92', zorder=0)
        for name, g in resp[phase].items():
            color, ls = styles.get(name, ('0.5', '-'))
            axes[0, col].loglog(f, np.abs(g), color=color, linestyle=ls, label=name)
            axes[1, col].semilogx(f, np.degrees(np.unwrap(np.angle(g))), color=color,
                                  linestyle=ls)
        axes[0, col].set_title(f'{phase} the change', fontsize=10, loc='left')
        axes[1, col].set_xlabel('frequency [Hz]')
        for ax in axes[:, col]:
            ax.grid(True, which='both', alpha=0.3)
    axes[0, 0].set_ylabel('|G| [m per unit command]')
    axes[1, 0].set_ylabel('phase [deg]')
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f'Bode plot of the identified ARX({structure.na},{structure.nb}) model '
                 f'(shaded: above the compared band)')
    paths.append(out_dir / 'bode.png')
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(9, 5), layout='constrained')
    ax = fig.subplots()
    for name, (t, y, stable) in steps.items():
        ax.plot(1e3 * t, y, color=RUN_COLORS.get(name, '0.5'),
                label=name + ('' if stable else ' (unstable on the linearised plant)'))
    ax.set_ylim(-0.5, 2.0)
    ax.axhline(1.0, color='0.4', linewidth=0.8, linestyle=':')
    ax.set_xlabel('time [ms]')
    ax.set_ylabel('position / reference step')
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title('Closed-loop step of the final controllers on the true (changed) plant',
                 fontsize=10, loc='left')
    paths.append(out_dir / 'step.png')
    fig.savefig(paths[-1], dpi=110)
    return paths
