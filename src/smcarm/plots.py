"""Figures: the paper's Figures 3–18 and an n-joint overview for any run.

Errors of the four laws span six orders of magnitude, so error figures show ``|error|`` on a log
axis over the whole run, beside a linear panel of the signed error during the first second (the
transient). Torque figures add an inset that zooms on 50 ms, where switching laws show their
chattering. Figures never re-run a simulation; they take :class:`~smcarm.result.Result` objects.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from .outputs import save_figure

COLORS = {"CTC": "tab:blue", "SMC": "tab:orange", "NFTSMC": "tab:green", "BIFTSMC": "tab:red"}
#: Switching laws are drawn first so that smooth ones stay visible on top.
_DRAW_ORDER = {"SMC": 0, "NFTSMC": 1, "CTC": 2, "BIFTSMC": 3}
_FLOOR = 1e-14
_TRANSIENT = 1.0
_ZOOM = (7.0, 7.05)


def _color(label: str, k: int) -> str:
    return COLORS.get(label, f"C{k % 10}")


def _ordered(results: Sequence) -> list:
    return sorted(results, key=lambda r: _DRAW_ORDER.get(r.controller, 99))


def _torque_style(label: str) -> dict:
    """Switching torques fill a band; smooth ones are drawn thicker on top of it."""
    if label in ("SMC", "NFTSMC"):
        return {"lw": 0.5, "alpha": 0.55}
    return {"lw": 1.3, "alpha": 1.0}


def _save(fig, path):
    if path is not None:
        save_figure(fig, path)  # atomic, in the formats and dpi of outputs.figure_options
        plt.close(fig)
    return fig


def error_figure(results: Sequence, signal: Callable, title: str, unit: str, path=None):
    """``|signal|`` on a log axis over the run, and the signed signal over the first second.

    Parameters
    ----------
    results : sequence of Result
    signal : callable
        ``signal(result) -> ndarray (N,)``, e.g. ``lambda r: r.x_ref[:, 0] - r.x[:, 0]``.
    title, unit : str
        Figure title and unit of the signal.
    path : str or Path, optional
        PNG to write (the figure is closed afterwards).
    """
    fig, (ax_log, ax_lin) = plt.subplots(1, 2, figsize=(11, 4.2),
                                         gridspec_kw={"width_ratios": [2.2, 1]})
    for k, r in enumerate(_ordered(results)):
        y = signal(r)
        c = _color(r.controller, k)
        ax_log.semilogy(r.t, np.maximum(np.abs(y), _FLOOR), color=c, lw=0.8, label=r.controller)
        m = r.t <= _TRANSIENT
        ax_lin.plot(r.t[m], y[m], color=c, lw=1.2)
    w0, w1 = results[0].window
    ax_log.axvspan(w0, w1, color="0.93", zorder=0, label="RMS window")
    ax_log.set(xlabel="time [s]", ylabel=f"|error| [{unit}] (log)", title=title)
    ax_log.grid(True, which="major", alpha=0.4)
    ax_log.legend(loc="lower right", fontsize=8, ncol=2)
    ax_lin.set(xlabel="time [s]", ylabel=f"error [{unit}]", title=f"first {_TRANSIENT:g} s")
    ax_lin.grid(True, alpha=0.4)
    ax_lin.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    fig.tight_layout()
    return _save(fig, path)


def path_figure(results: Sequence, title: str = "End-effector path", path=None):
    """Desired and actual end-effector paths in the plane, with a zoom on the start."""
    fig, (ax, axz) = plt.subplots(1, 2, figsize=(11, 5))
    ref = results[0].x_ref
    for a in (ax, axz):
        a.plot(ref[:, 0], ref[:, 1], "k--", lw=1.5, label="desired")
    for k, r in enumerate(_ordered(results)):
        c = _color(r.controller, k)
        for a in (ax, axz):
            a.plot(r.x[:, 0], r.x[:, 1], color=c, lw=1.0, label=r.controller)
    ax.set(xlabel="X [m]", ylabel="Y [m]", title=title, aspect="equal")
    ax.legend(fontsize=8)
    # zoom around the starting point, where the transients are
    x0 = ref[0]
    m = results[0].t <= 0.5
    span = max(2e-3, max(float(np.max(np.abs(r.x[m] - r.x_ref[m]))) for r in results) * 3)
    axz.set(xlim=(x0[0] - span, x0[0] + span), ylim=(x0[1] - span, x0[1] + 3 * span),
            xlabel="X [m]", ylabel="Y [m]", title="zoom on the start (t ≤ 0.5 s)")
    axz.ticklabel_format(useOffset=False)
    for a in (ax, axz):
        a.grid(True, alpha=0.4)
    fig.tight_layout()
    return _save(fig, path)


def path_figure_3d(results: Sequence, title: str = "End-effector path", path=None):
    """A 3-D path as three projections (x–y, x–z, y–z) plus ``|x_ref − x|`` over time (log)."""
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.2))
    ref = results[0].x_ref
    labels = results[0].task_labels
    for a, (i, j) in zip(axes[:3], ((0, 1), (0, 2), (1, 2)), strict=True):
        a.plot(ref[:, i], ref[:, j], "k--", lw=1.5, label="desired")
        for k, r in enumerate(_ordered(results)):
            a.plot(r.x[:, i], r.x[:, j], color=_color(r.controller, k), lw=0.9,
                   label=r.controller)
        a.set(xlabel=f"{labels[i]} [m]", ylabel=f"{labels[j]} [m]")
        a.set_aspect("equal", adjustable="datalim")  # a flat path keeps a readable panel
        a.grid(True, alpha=0.4)
        a.ticklabel_format(useOffset=False)
    axes[0].legend(fontsize=7)
    axes[0].set_title(title, fontsize=10)
    for k, r in enumerate(_ordered(results)):
        err = np.linalg.norm(r.x_ref - r.x, axis=1)
        axes[3].semilogy(r.t, np.maximum(err, _FLOOR), color=_color(r.controller, k), lw=0.8)
    axes[3].set(xlabel="time [s]", ylabel="|x_ref − x| [m] (log)", title="position error")
    axes[3].grid(True, alpha=0.4)
    fig.tight_layout()
    return _save(fig, path)


def torque_figure(results: Sequence, title: str = "Control torques", path=None):
    """Torque of every joint, one panel each, with an inset zoom of 50 ms."""
    n = results[0].n
    if n > 3:  # many joints: a grid of small panels instead of tall stacked ones
        cols = 2
        rows = (n + 1) // 2
        fig, grid = plt.subplots(rows, cols, figsize=(13, 2.4 * rows + 0.6), squeeze=False,
                                 sharex=True)
        for i, ax in enumerate(grid.ravel()):
            if i >= n:
                ax.set_visible(False)
                continue
            for k, r in enumerate(_ordered(results)):
                ax.plot(r.t, r.tau[:, i], color=_color(r.controller, k), label=r.controller,
                        **_torque_style(r.controller))
            ax.set_ylabel(f"τ{i + 1} [N·m]", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, alpha=0.4)
        grid[0, 0].legend(loc="lower left", fontsize=7, ncol=4)
        fig.suptitle(title)
        fig.tight_layout()
        return _save(fig, path)
    fig, axes = plt.subplots(n, 1, figsize=(11, 3.3 * n), squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ins = ax.inset_axes([0.62, 0.55, 0.36, 0.4])
        for k, r in enumerate(_ordered(results)):
            c = _color(r.controller, k)
            ax.plot(r.t, r.tau[:, i], color=c, label=r.controller, **_torque_style(r.controller))
            m = (r.t >= _ZOOM[0]) & (r.t <= _ZOOM[1])
            ins.plot(r.t[m], r.tau[m, i], color=c, lw=0.9)
        ins.set_title(f"zoom {_ZOOM[0]:g}–{_ZOOM[1]:g} s", fontsize=7)
        ins.tick_params(labelsize=6)
        ax.set(ylabel=f"τ{i + 1} [N·m]")
        ax.grid(True, alpha=0.4)
        if i == 0:
            ax.set_title(title)
            ax.legend(loc="lower left", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return _save(fig, path)


def paper_figures(results: Sequence, case: int, out_dir: Path, tag: str = "") -> list[Path]:
    """The eight figures of one case, numbered as in the paper (3–10 or 11–18).

    ``tag`` is appended to the case in every title (e.g. ``" (realistic)"``).
    """
    out_dir = Path(out_dir)
    first = 3 if case == 1 else 11
    c = f"case {case}{tag}"
    def err(kind, j):
        ref, act = {"x": ("x_ref", "x"), "q": ("q_ref", "q"), "dq": ("dq_ref", "dq")}[kind]
        return lambda r: getattr(r, ref)[:, j] - getattr(r, act)[:, j]

    # (file suffix, signal, title, unit) in the paper's order: X, Y, q1, q2, q̇1, q̇2
    errors = [("error_x", err("x", 0), "end-effector error, X direction", "m"),
              ("error_y", err("x", 1), "end-effector error, Y direction", "m"),
              ("error_q1", err("q", 0), "joint 1 position error", "rad"),
              ("error_q2", err("q", 1), "joint 2 position error", "rad"),
              ("error_dq1", err("dq", 0), "joint 1 velocity error", "rad/s"),
              ("error_dq2", err("dq", 1), "joint 2 velocity error", "rad/s")]
    specs = [("path", lambda p: path_figure(results, f"{c}: assigned and actual path", p))]
    specs += [(name, lambda p, s=sig, t=title, u=unit: error_figure(results, s, f"{c}: {t}", u, p))
              for name, sig, title, unit in errors]
    specs.append(("torque", lambda p: torque_figure(results, f"{c}: control inputs", p)))
    paths = []
    for k, (name, make) in enumerate(specs):
        p = out_dir / f"fig{first + k:02d}_case{case}_{name}.png"
        make(p)
        paths.append(p)
    return paths


def plot_comparison(results: Sequence, path=None, title: str | None = None):
    """n-joint overview: one row per joint with ``|e_i|``, ``|ė_i|`` (log) and ``τ_i``.

    Scales to 6- and 7-joint arms as a grid of small panels.
    """
    n = results[0].n
    fig, axes = plt.subplots(n, 3, figsize=(13, 1.9 * n + 1.0), squeeze=False, sharex=True)
    for k, r in enumerate(_ordered(results)):
        c = _color(r.controller, k)
        for i in range(n):
            axes[i, 0].semilogy(r.t, np.maximum(np.abs(r.e[:, i]), _FLOOR), color=c, lw=0.7,
                                label=r.controller)
            axes[i, 1].semilogy(r.t, np.maximum(np.abs(r.de[:, i]), _FLOOR), color=c, lw=0.7)
            axes[i, 2].plot(r.t, r.tau[:, i], color=c, **_torque_style(r.controller))
    for i in range(n):
        axes[i, 0].set_ylabel(f"joint {i + 1}", fontsize=9)
        for a in axes[i]:
            a.grid(True, alpha=0.4)
            a.tick_params(labelsize=7)
    axes[0, 0].set_title("|position error| [rad]", fontsize=9)
    axes[0, 1].set_title("|velocity error| [rad/s]", fontsize=9)
    axes[0, 2].set_title("torque [N·m]", fontsize=9)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, ncol=2, loc="lower left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def montecarlo_figure(data: dict, metrics: Sequence[str], path=None, title: str | None = None):
    """Distributions of Monte Carlo metrics: one box plot per metric, one box per controller.

    Parameters
    ----------
    data : dict
        ``{controller: {metric: ndarray of values over the successful runs}}``.
    metrics : sequence of str
        Metric names, one panel each; log axis (values span orders of magnitude).
    path : str or Path, optional
        PNG to write.
    """
    labels = list(data)
    k = len(metrics)
    ncol = min(k, 4)
    nrow = (k + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol + 0.6, 3.3 * nrow), squeeze=False)
    for ax, m in zip(axes.ravel(), metrics, strict=False):
        vals = [np.maximum(data[lab][m], _FLOOR) for lab in labels]
        keep = [i for i, v in enumerate(vals) if len(v)]
        if keep:
            bp = ax.boxplot([vals[i] for i in keep], whis=(5, 95), showfliers=True,
                            flierprops={"markersize": 2, "alpha": 0.4}, patch_artist=True)
            for patch, i in zip(bp["boxes"], keep, strict=True):
                patch.set_facecolor(_color(labels[i], i))
                patch.set_alpha(0.6)
            ax.set_xticks(range(1, len(keep) + 1), [labels[i] for i in keep], fontsize=8)
        ax.set_yscale("log")
        ax.set_title(m, fontsize=10)
        ax.grid(True, which="major", axis="y", alpha=0.4)
    for ax in axes.ravel()[k:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(f"{title} (whiskers 5-95 %)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
