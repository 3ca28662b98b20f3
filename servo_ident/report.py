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
Figures of the identification report, in the style of the seed paper.

* :func:`plot_theta` - time courses of the estimates theta-hat (paper Figs. 3-4);
* :func:`plot_lambda` - the forgetting factor computed at each sample (Fig. 5);
* :func:`plot_errors` - ``|e|`` of the a-priori error and its autocorrelation R(tau) with the
  99 % bounds (Figs. 7-8);
* :func:`plot_orders` - the order comparison n = 1..N (RMS, AIC, R(tau) per order);
* :func:`plot_validation` - measured output against one-step prediction and simulation;
* :func:`plot_identification` - one summary page of a single run (``identify --plot``);
* :func:`plot_bode` - Bode plot of identified ARX models (python-control).

Figures are built as ``matplotlib.figure.Figure`` objects rendered by the Agg canvas (no
pyplot, so importing this module changes no global backend); every function writes one PNG.
The data set's sample time is not known, so the time axis is the sample index k.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from matplotlib.figure import Figure
from matplotlib.lines import Line2D
import numpy as np

from servo_ident.estimation.validation import autocorrelation, DEFAULT_MAX_LAG

DPI = 120
LAMBDA_NAMES = {
    'rls': 'lambda (constant)',
    'wrls': 'lambda_t (time-varying schedule -> 1)',
    'awrls': 'phi (adaptive directional forgetting)',
}


@dataclass(frozen=True)
class Run:
    """
    The trajectory of one recursive estimator, for plotting.

    Attributes
    ----------
    label : str
        Legend text (e.g. the method name).
    method : str
        Method name (selects the name of the forgetting factor).
    k : numpy.ndarray
        Sample index of the target y of each update.
    theta : numpy.ndarray
        Estimates, shape (N, n_params).
    lam : numpy.ndarray
        Forgetting factor computed at each update.
    error : numpy.ndarray
        A-priori prediction error of each update.

    """

    label: str
    method: str
    k: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    error: np.ndarray


def _save(fig, path: str | Path) -> Path:
    """Write the figure as PNG and close it."""
    p = Path(path)
    fig.savefig(p, dpi=DPI)
    return p


def _robust_limits(values: Sequence[np.ndarray], extra: Sequence[float] = ()) -> tuple:
    """Return y limits that show the converged behaviour, not the start-up transient."""
    data = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values]
                          + [np.asarray(extra, dtype=float)])
    data = data[np.isfinite(data)]
    if data.size == 0:
        return (-1.0, 1.0)
    lo, hi = np.percentile(data, [2.0, 98.0])
    if extra:
        lo, hi = min(lo, min(extra)), max(hi, max(extra))
    span = hi - lo
    pad = 0.25 * span if span > 0 else max(abs(hi), 1.0) * 0.1
    return (lo - pad, hi + pad)


def _mark_split(ax, split: Optional[int]) -> None:
    """Draw the estimation/validation boundary."""
    if split is not None:
        ax.axvline(split, color='0.4', linestyle=':', linewidth=1.0)


def plot_theta(runs: Sequence[Run], labels: Sequence[str], path: str | Path, *,
               reference: Optional[Sequence[float]] = None, split: Optional[int] = None,
               title: str = '') -> Path:
    """
    Plot the parameter estimates against the sample index (paper Figs. 3-4).

    One panel per parameter, the ``a`` coefficients in the left column and the ``b``
    coefficients in the right one, all runs overlaid. ``reference`` (e.g. the batch LS fit)
    is drawn as a dashed line; ``split`` marks the end of the estimation samples. The y range
    follows the converged values, so the start-up transient may leave the panel.
    """
    names_a = [lab for lab in labels if lab.startswith('a')]
    names_b = [lab for lab in labels if lab.startswith('b')]
    rows = max(len(names_a), len(names_b))
    fig = Figure(figsize=(11, 1.9 * rows + 1.2), layout='constrained')
    axes = fig.subplots(rows, 2, sharex=True, squeeze=False)
    for col, names in enumerate((names_a, names_b)):
        for row in range(rows):
            ax = axes[row, col]
            if row >= len(names):
                ax.set_visible(False)
                continue
            i = list(labels).index(names[row])
            extra = []
            for run in runs:
                ax.plot(run.k, run.theta[:, i], linewidth=1.1, label=run.label)
            if reference is not None:
                ax.axhline(reference[i], color='k', linestyle='--', linewidth=1.0,
                           label='batch LS (estimation samples)')
                extra = [reference[i]]
            ax.set_ylim(*_robust_limits([run.theta[:, i] for run in runs], extra))
            _mark_split(ax, split)
            ax.set_ylabel(f'{names[row]} estimate')
            ax.grid(True, alpha=0.3)
        last = axes[len(names) - 1, col] if names else None
        if last is not None:
            last.set_xlabel('sample k')
            last.tick_params(labelbottom=True)
    handles, texts = axes[0, 0].get_legend_handles_labels()
    if split is not None:
        handles.append(Line2D([], [], color='0.4', linestyle=':'))
        texts.append(f'end of estimation samples (k = {split})')
    spare = [ax for ax in axes.ravel() if not ax.get_visible()]
    if spare:                       # an empty panel (na != nb) holds the legend
        spare[-1].set_visible(True)
        spare[-1].axis('off')
        spare[-1].legend(handles, texts, loc='center', frameon=False, fontsize=10)
    else:
        fig.legend(handles, texts, loc='outside lower center', ncol=min(len(texts), 3),
                   frameon=False, fontsize=9)
    fig.suptitle(title or 'Parameter estimates theta-hat', fontsize=11)
    return _save(fig, path)


def plot_lambda(runs: Sequence[Run], path: str | Path, *, split: Optional[int] = None,
                title: str = '') -> Path:
    """
    Plot the forgetting factor computed at each sample, one panel per run (paper Fig. 5).

    RLS shows its constant lambda, WRLS the schedule ``lambda_t -> 1``, AWRLS the adaptive
    directional factor phi (typically 0.02 to 0.45, on its own axis).
    """
    fig = Figure(figsize=(10, 2.2 * len(runs) + 0.8), layout='constrained')
    axes = fig.subplots(len(runs), 1, sharex=True, squeeze=False)
    for ax, run in zip(axes[:, 0], runs):
        ax.plot(run.k, run.lam, linewidth=1.0, color='C0')
        name = LAMBDA_NAMES.get(run.method, 'forgetting factor')
        ax.set_ylabel('factor')
        ax.set_title(f'{run.label}: {name}   (last {run.lam[-1]:.4g}, '
                     f'mean {np.mean(run.lam):.4g})', fontsize=10, loc='left')
        lo, hi = float(np.min(run.lam)), float(np.max(run.lam))
        pad = 0.05 * (hi - lo) if hi > lo else 0.01
        ax.set_ylim(lo - pad, hi + pad)
        _mark_split(ax, split)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel('sample k')
    fig.suptitle(title or 'Forgetting factor computed at each update', fontsize=11)
    return _save(fig, path)


def plot_errors(runs: Sequence[Run], path: str | Path, *, max_lag: int = DEFAULT_MAX_LAG,
                threshold: float = 0.05, from_k: Optional[int] = None,
                split: Optional[int] = None, title: str = '') -> Path:
    """
    Plot ``|e|`` of the a-priori error and its autocorrelation R(tau) (paper Figs. 7-8).

    One row per run: ``|e|`` against k on a log axis (left) and R(tau), tau = 0..max_lag,
    with the 99 % bounds ``+-2.58/sqrt(N)`` (right). R(tau) uses the updates with
    ``k >= from_k`` (all when None), so the start-up transient can be left out.
    """
    fig = Figure(figsize=(12, 2.5 * len(runs) + 0.8), layout='constrained')
    axes = fig.subplots(len(runs), 2, squeeze=False, gridspec_kw={'width_ratios': (1.7, 1.0)})
    for row, run in enumerate(runs):
        ax_e, ax_r = axes[row]
        mag = np.abs(run.error)
        floor = max(float(np.percentile(mag, 1)), 1e-12)
        ax_e.semilogy(run.k, np.maximum(mag, floor), linewidth=0.7, color='C0')
        _mark_split(ax_e, split)
        ax_e.set_ylabel('|e| (y units)')
        ax_e.set_title(f'{run.label}: |a-priori error|', fontsize=10, loc='left')
        ax_e.grid(True, which='both', alpha=0.3)
        chosen = run.error if from_k is None else run.error[run.k >= from_k]
        test = autocorrelation(chosen, max_lag=max_lag, threshold=threshold)
        _stem_correlation(ax_r, test)
        verdict = 'white' if test.passed else 'NOT white'
        span = '' if from_k is None else f', k >= {from_k}'
        ax_r.set_title(f'R(tau){span}: {100 * test.fraction_outside:.0f} % outside -> '
                       f'{verdict}', fontsize=10, loc='left')
    axes[-1, 0].set_xlabel('sample k')
    axes[-1, 1].set_xlabel('lag tau (samples)')
    fig.suptitle(title or 'Prediction error and its normalised autocorrelation', fontsize=11)
    return _save(fig, path)


def _correlation_limits(tests: Sequence) -> tuple:
    """Return y limits that show every tested lag, the bounds and R(0) of the tests."""
    low = min(min(-1.5 * t.bound, float(np.min(t.r[t.tested])) - 0.05) for t in tests)
    high = max(max(1.5 * t.bound, float(np.max(t.r)) + 0.05) for t in tests)
    return low, min(high, 1.08)


def _stem_correlation(ax, test, limits: Optional[tuple] = None) -> None:
    """Draw a correlation test: stems, the 99 % bounds (red dashed) and the zero line."""
    lags = test.lags
    ax.vlines(lags, 0.0, test.r, color='C0', linewidth=1.4)
    outside = (np.abs(test.r) > test.bound) & test.tested
    ax.plot(lags[~outside], test.r[~outside], 'o', color='C0', markersize=3.5)
    ax.plot(lags[outside], test.r[outside], 'o', color='C3', markersize=4.5,
            label='outside the bounds')
    ax.axhline(test.bound, color='C3', linestyle='--', linewidth=1.0)
    ax.axhline(-test.bound, color='C3', linestyle='--', linewidth=1.0,
               label=f'99 % bounds +-2.58/sqrt(N) = +-{test.bound:.3f}')
    ax.axhline(0.0, color='k', linewidth=0.6)
    ax.set_ylabel('R(tau)')
    ax.set_ylim(*(limits or _correlation_limits([test])))
    ax.legend(loc='upper right', fontsize=8, frameon=False)
    ax.grid(True, alpha=0.3)


def plot_orders(records: Sequence, path: str | Path, *, title: str = '') -> Path:
    """
    Plot an order comparison (:func:`~servo_ident.estimation.validation.compare_orders`).

    Top: one-step RMS on the estimation and validation samples and simulation RMS against
    n, and AIC against n. Bottom: R(tau) of the validation residuals per order with the 99 %
    bounds, titled with the whiteness verdict (the paper's n = 2 vs n = 3 comparison).
    """
    orders = [r.order for r in records]
    n = len(records)
    fig = Figure(figsize=(max(10, 3.2 * n), 7.2), layout='constrained')
    grid = fig.add_gridspec(2, n, height_ratios=(1.0, 1.0))
    top = grid[0, :].subgridspec(1, 2, wspace=0.3)
    ax_rms = fig.add_subplot(top[0, 0])
    ax_rms.plot(orders, [r.rms_estimation for r in records], 'o-',
                label='one-step, estimation samples')
    ax_rms.plot(orders, [r.validation.rms_one_step for r in records], 's-',
                label='one-step, validation samples')
    ax_rms.set_ylabel('one-step RMS (y units)')
    ax_rms.set_xlabel('order n (na = nb = n)')
    ax_sim = ax_rms.twinx()
    sims = [r.validation.rms_simulation for r in records]
    ax_sim.plot(orders, sims, '^--', color='C2', label='simulation, validation samples')
    ax_sim.set_ylabel('simulation RMS (y units)', color='C2')
    finite = [s for s in sims if np.isfinite(s)]
    if finite:
        ax_sim.set_ylim(0.0, 1.2 * max(finite))
    lines = ax_rms.get_legend_handles_labels()
    lines2 = ax_sim.get_legend_handles_labels()
    ax_rms.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc='upper right')
    ax_rms.set_xticks(orders)
    ax_rms.grid(True, alpha=0.3)
    ax_rms.set_title('RMS errors', fontsize=10, loc='left')
    ax_aic = fig.add_subplot(top[0, 1])
    ax_aic.plot(orders, [r.aic for r in records], 'o-', color='C4')
    best = min(records, key=lambda r: r.aic)
    ax_aic.plot([best.order], [best.aic], '*', color='C3', markersize=14,
                label=f'minimum AIC: n = {best.order}')
    ax_aic.set_xticks(orders)
    ax_aic.set_xlabel('order n')
    ax_aic.set_ylabel('AIC = N ln V + 2 p')
    ax_aic.legend(fontsize=8)
    ax_aic.grid(True, alpha=0.3)
    ax_aic.set_title('Akaike information criterion (estimation samples)', fontsize=10,
                     loc='left')
    limits = _correlation_limits([rec.validation.whiteness for rec in records])
    for col, rec in enumerate(records):
        ax = fig.add_subplot(grid[1, col])
        test = rec.validation.whiteness
        _stem_correlation(ax, test, limits)
        verdict = 'white' if test.passed else 'NOT white'
        ax.set_title(f'n = {rec.order}: {100 * test.fraction_outside:.0f} % outside -> '
                     f'{verdict}', fontsize=10, loc='left')
        ax.set_xlabel('lag tau (samples)')
        handles, texts = ax.get_legend_handles_labels()
        ax.get_legend().remove()
        if col:
            ax.set_ylabel('')
    fig.legend(handles, texts, loc='outside lower center', ncol=2, fontsize=9, frameon=False)
    fig.suptitle(title or 'Order comparison: batch LS ARX(n, n), residuals on the '
                 'validation samples', fontsize=11)
    return _save(fig, path)


def plot_validation(k: np.ndarray, y: np.ndarray, one_step: np.ndarray, simulation: np.ndarray,
                    path: str | Path, *, y_label: str = 'y', title: str = '') -> Path:
    """Plot the measured output, the one-step prediction and the free-run simulation."""
    fig = Figure(figsize=(11, 6), layout='constrained')
    axes = fig.subplots(2, 1, sharex=True)
    rms_1 = float(np.sqrt(np.mean((y - one_step) ** 2)))
    with np.errstate(over='ignore', invalid='ignore'):
        rms_s = float(np.sqrt(np.mean((y - simulation) ** 2)))
    axes[0].plot(k, y, color='k', linewidth=1.0, label=f'measured {y_label}')
    axes[0].plot(k, one_step, color='C1', linewidth=0.9,
                 label=f'one-step prediction (RMS {rms_1:.4g})')
    axes[0].set_ylabel(y_label)
    axes[0].legend(fontsize=8, loc='upper right')
    axes[0].grid(True, alpha=0.3)
    axes[1].plot(k, y, color='k', linewidth=1.0, label=f'measured {y_label}')
    axes[1].plot(k, simulation, color='C2', linewidth=0.9,
                 label=f'free-run simulation (RMS {rms_s:.4g})')
    axes[1].set_ylim(*_robust_limits([y], [float(np.min(y)), float(np.max(y))]))
    axes[1].set_ylabel(y_label)
    axes[1].set_xlabel('sample k')
    axes[1].legend(fontsize=8, loc='upper right')
    axes[1].grid(True, alpha=0.3)
    fig.suptitle(title or 'Validation of the identified model', fontsize=11)
    return _save(fig, path)


def plot_identification(run: Run, labels: Sequence[str], path: str | Path, *,
                        max_lag: int = DEFAULT_MAX_LAG, threshold: float = 0.05,
                        settle: int = 0, title: str = '') -> Path:
    """
    Write a one-page summary of one run: theta-hat, the factor, ``|e|`` and R(tau).

    The four panels are the paper's Figs. 3-4, 5 and 7-8 for a single estimator. R(tau) uses
    the a-priori errors after the first ``settle`` updates (shaded in the ``|e|`` panel).
    """
    fig = Figure(figsize=(12, 7.5), layout='constrained')
    axes = fig.subplots(2, 2)
    ax = axes[0, 0]
    for i, lab in enumerate(labels):
        ax.plot(run.k, run.theta[:, i], linewidth=1.0, label=lab)
    ax.set_ylim(*_robust_limits([run.theta]))
    ax.set_xlabel('sample k')
    ax.set_ylabel('estimate')
    ax.set_title('theta-hat (Figs. 3-4)', fontsize=10, loc='left')
    ax.legend(fontsize=8, ncol=2, loc='upper right')
    ax.grid(True, alpha=0.3)
    ax = axes[0, 1]
    ax.plot(run.k, run.lam, linewidth=1.0)
    lo, hi = float(np.min(run.lam)), float(np.max(run.lam))
    pad = 0.05 * (hi - lo) if hi > lo else 0.01
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlabel('sample k')
    ax.set_ylabel('factor')
    ax.set_title(f'{LAMBDA_NAMES.get(run.method, "forgetting factor")} (Fig. 5)', fontsize=10,
                 loc='left')
    ax.grid(True, alpha=0.3)
    ax = axes[1, 0]
    mag = np.abs(run.error)
    ax.semilogy(run.k, np.maximum(mag, max(float(np.percentile(mag, 1)), 1e-12)),
                linewidth=0.7)
    ax.set_xlabel('sample k')
    ax.set_ylabel('|e| (y units)')
    ax.set_title('|a-priori error| (Figs. 7-8)', fontsize=10, loc='left')
    ax.grid(True, which='both', alpha=0.3)
    if 0 < settle < run.k.size:
        ax.axvspan(run.k[0], run.k[settle], color='0.85', zorder=0,
                   label=f'start-up: first {settle} updates, not in R(tau)')
        ax.legend(fontsize=8, loc='lower right')
    test = autocorrelation(run.error[settle:], max_lag=max_lag, threshold=threshold)
    _stem_correlation(axes[1, 1], test)
    axes[1, 1].set_xlabel('lag tau (samples)')
    verdict = 'white' if test.passed else 'NOT white'
    axes[1, 1].set_title(f'R(tau) of e: {100 * test.fraction_outside:.0f} % of lags outside '
                         f'-> {verdict}', fontsize=10, loc='left')
    fig.suptitle(title or f'{run.label}', fontsize=11)
    return _save(fig, path)


def plot_bode(models: Sequence[tuple], na: int, nb: int, d: int, path: str | Path, *,
              title: str = '') -> Path:
    """
    Plot magnitude and phase of identified ARX models ``(label, theta)`` (python-control).

    The sample time of a data set is not known, so the frequency axis is normalised:
    cycles per sample from 1e-3 to 0.45 (0.9 Nyquist), ``G(e^{j 2 pi f})`` of
    docs/estimators.md section 1 via :func:`servo_ident.control.analysis.bode_data`.
    """
    from servo_ident.control.analysis import bode_data
    from servo_ident.control.model import ArxModel
    fig = Figure(figsize=(10, 7), layout='constrained')
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    for label, theta in models:
        f, mag, phase = bode_data(ArxModel(theta, na=na, nb=nb, d=d, T0=1.0), f_min=1e-3,
                                  f_max=0.45, n=400)
        ax_m.loglog(f, mag, linewidth=1.2, label=label)
        ax_p.semilogx(f, phase, linewidth=1.2, label=label)
    ax_m.set_ylabel('|G|')
    ax_p.set_ylabel('phase [deg]')
    ax_p.set_xlabel('frequency [cycles per sample]')
    for ax in (ax_m, ax_p):
        ax.grid(True, which='both', alpha=0.3)
    ax_m.legend(fontsize=9)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
