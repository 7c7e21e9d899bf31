"""Figures: the paper's Figures 3–18 and an n-joint overview for any run.

Errors of the four laws span six orders of magnitude, so error figures show ``|error|`` on a log
axis over the whole run, beside a linear panel of the signed error during the first second (the
transient). The log axis starts a decade below the 1st percentile of ``|error|`` over the metric
window, so the exact zero at ``t = 0`` does not stretch it. Torque figures add a zoom on 50 ms,
beside each joint, where switching laws show their chattering. Figures never re-run a simulation;
they take :class:`~smcarm.analysis.result.Result` objects.

Every law gets a colour (a colour-blind-safe palette, by its order in the figure) and a line style.
Laws whose torque switches (:attr:`smcarm.laws.base.ControlLaw.switching`) are drawn thin and
translucent underneath; smooth laws are drawn on top, each later one thinner and broken so that
coinciding curves stay visible. Figures are built on :class:`matplotlib.figure.Figure`, without
pyplot, so a notebook's backend is left as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib import patheffects
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from smcarm.outputs.folders import save_figure

#: Okabe & Ito's colour-blind-safe palette (yellow left out: too pale on white), ordered so that
#: neighbours in the paper's order (CTC, SMC, NFTSMC, BIFTSMC) contrast.
PALETTE = ("#000000", "#D55E00", "#56B4E9", "#CC79A7", "#009E73", "#E69F00", "#0072B2")
#: The bench report's 20 law colours: matplotlib's ``tab20``, its ten strong hues first and
#: then the ten light ones shifted by five, so that neighbours in the style order differ in hue
#: (a bench of every law outnumbers :data:`PALETTE`; the paper's figures keep it).
REPORT_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                  "#7f7f7f", "#bcbd22", "#17becf", "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d",
                  "#9edae5", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5")
#: The bench report's 20 marker shapes, one per colour of :data:`REPORT_PALETTE`: the filled
#: shapes first, then star polygons ``(sides, 1, 0)`` and asterisks ``(arms, 2, 0)``, so that
#: a colour-blind reader (or a grey print) still tells the laws apart by shape.
REPORT_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "p", "h", "*", "d",
                  (4, 1, 0), (6, 1, 0), (8, 1, 0), "+", "x", (3, 2, 0), (5, 2, 0))
#: Line styles, taken in turn by the laws of each kind (switching or smooth).
LINESTYLES = ("-", "--", "-.", ":")
#: The desired path: grey dots on top, thin enough for the zoom on the start.
_DESIRED = {"color": "0.4", "ls": (0, (1, 1.5)), "lw": 1.6}
_TRANSIENT = 1.0
_ZOOM = (7.0, 7.05)


@dataclass(frozen=True)
class LawStyle:
    """How one law is drawn in every figure.

    Attributes
    ----------
    label : str
        The law's display name.
    color : str
        Colour, from :data:`PALETTE` by the law's order in the figure.
    linestyle : str or tuple
        From :data:`LINESTYLES`, by the law's order among the laws of its kind (a dash tuple
        past the first turn of the palette).
    lw, alpha, zorder : float
        Width, opacity and stacking: switching laws thin, translucent and underneath.
    switching : bool
        Whether the law's torque switches (see :class:`~smcarm.laws.base.ControlLaw`).
    """

    label: str
    color: str
    linestyle: str | tuple
    lw: float
    alpha: float
    zorder: float
    switching: bool

    def kw(self, scale: float = 1.0) -> dict:
        """Keyword arguments for ``Axes.plot`` of a torque; ``scale`` multiplies the width."""
        return {"color": self.color, "ls": self.linestyle, "lw": self.lw * scale,
                "alpha": self.alpha, "zorder": self.zorder}

    def trace(self, lw: float = 0.9) -> dict:
        """Keyword arguments for an error or a path: every law opaque, of one width.

        Only torques switch at the sampling rate; errors and paths of every law are lines that a
        reader follows, so they are drawn alike, in the stacking order of the torques.
        """
        return {"color": self.color, "ls": self.linestyle, "lw": lw, "zorder": self.zorder}

    def handle(self) -> Line2D:
        """A legend entry, opaque and wide enough to read even for a translucent law."""
        return Line2D([], [], color=self.color, ls=self.linestyle, lw=max(self.lw, 1.6),
                      label=self.label)


def is_switching(label: str) -> bool:
    """Whether the registered law with this label (or key) has a switching torque.

    Labels that name no registered law count as smooth.
    """
    from smcarm.laws import REGISTRY

    for law in REGISTRY.values():
        if label in (law.label, law.key):
            return law.switching
    return False


#: Line styles in the order laws take them (a law's index k takes ``_LAW_LINESTYLES[k % 4]``);
#: the fourth law, BIFTSMC, is dashed so that a CTC curve it coincides with still shows.
_LAW_LINESTYLES = ("-", "-.", ":", "--")


def law_index(label: str) -> tuple[int, int]:
    """The fixed place of a law in smcarm's style order, and its observer's.

    Built-in laws take their registry order (CTC 0, SMC 1, NFTSMC 2, BIFTSMC 3, …), plugins
    and laws registered at run time follow in key order, and a law with a disturbance
    observer (``"BIFTSMC+NDOB"``) takes its base law's place and the observer's rank
    (1, 2, … in ``OBSERVERS``; 0 without one). Labels that name no registered law return
    ``(-1, 0)``.
    """
    from smcarm.laws import OBSERVERS, REGISTRY
    from smcarm.laws.registry import _BUILTIN

    base, _, obs = label.partition("+")
    keys = [law.key for law in _BUILTIN]
    keys += sorted(k for k in REGISTRY if k not in keys and "+" not in k)
    for i, k in enumerate(keys):
        law = REGISTRY[k] if k in REGISTRY else None
        if base.lower() == k or (law is not None and base == law.label):
            rank = list(OBSERVERS).index(obs.lower()) + 1 if obs.lower() in OBSERVERS else 0
            return i, rank
    return -1, 0


def law_styles(labels: Sequence[str], switching: Sequence[bool] | None = None) -> list[LawStyle]:
    """One :class:`LawStyle` per law, in the figure's order.

    Parameters
    ----------
    labels : sequence of str
        The laws in the order they appear in the figure (and its legend).
    switching : sequence of bool, optional
        Whether each law switches; by default looked up in the registry (:func:`is_switching`).

    Notes
    -----
    Colour and line style follow the law, not its place in the figure: a registered law of index
    ``k`` (:func:`law_index`) takes colour ``PALETTE[k % 7]`` and line style
    ``_LAW_LINESTYLES[k % 4]``, so BIFTSMC looks the same in ``reproduce``, in a three-law
    ``run`` and in a Monte Carlo figure; an observer shifts the line style by its rank. Labels
    that name no registered law take the indices after the registered ones, in figure order.
    No two laws of one figure share a (colour, line style) pair; a clash (28 laws apart) moves
    the later one to a dash pattern of its own.
    """
    sw = [is_switching(lab) for lab in labels] if switching is None else list(switching)
    from smcarm.laws import REGISTRY

    seen = {True: 0, False: 0}
    unknown = 0
    used: set = set()
    out = []
    for lab, s in zip(labels, sw, strict=True):
        k, rank = law_index(lab)
        if k < 0:
            k = len(REGISTRY) + unknown
            unknown += 1
        color = PALETTE[k % len(PALETTE)]
        ls = _LAW_LINESTYLES[(k + rank) % len(_LAW_LINESTYLES)]
        turn = 0
        while (color, ls) in used:  # a clash: a dash pattern of that turn's own
            turn += 1
            ls = (0, (1 + 2 * turn, 1 + turn))
        used.add((color, ls))
        j = seen[s]
        seen[s] += 1
        if s:
            out.append(LawStyle(lab, color, ls, 0.6, 0.45, 1.0 + 0.01 * k, s))
        else:  # each later smooth law thinner and on top, so coinciding curves both show
            out.append(LawStyle(lab, color, ls, max(2.2 - 0.5 * j, 1.0), 1.0, 3.0 + 0.01 * k,
                                s))
    return out


def _styles(results: Sequence) -> list[LawStyle]:
    return law_styles([r.controller for r in results])


def _legend(fig, styles: Sequence[LawStyle], extra: Sequence = ()) -> None:
    """One legend for the figure, below the panels, where it covers no data."""
    handles = [s.handle() for s in styles] + list(extra)
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 7),
               fontsize=9, frameon=False)


def _positive(a: np.ndarray) -> np.ndarray:
    """``|a|`` with exact zeros as NaN: a log axis has no place for them (``e(0) = 0``)."""
    a = np.abs(np.asarray(a, dtype=float))
    return np.where(a > 0.0, a, np.nan)


def log_floor(series: Sequence[tuple[np.ndarray, np.ndarray]],
              window: tuple[float, float]) -> float | None:
    """Lower limit of a log error axis: a decade below the smallest 1st percentile.

    Parameters
    ----------
    series : sequence of (t, values)
        Each law's times and ``|values|``.
    window : (float, float)
        The metric window; the percentile is taken over its samples, ignoring zeros and NaN.

    Returns
    -------
    float or None
        A whole decade, or ``None`` when no series has a positive value in the window.
    """
    w0, w1 = window
    p1 = []
    for t, v in series:
        v = np.abs(np.asarray(v, dtype=float))[(t >= w0) & (t <= w1)]
        v = v[np.isfinite(v) & (v > 0.0)]
        if v.size:
            p1.append(np.percentile(v, 1.0))
    if not p1:
        return None
    return float(10.0 ** (np.floor(np.log10(min(p1))) - 1.0))


def _set_log_floor(ax, series, window) -> None:
    lo = log_floor(series, window)
    if lo is not None:
        ax.set_ylim(bottom=lo)


def _figure(figsize: tuple[float, float]) -> Figure:
    return Figure(figsize=figsize, layout="constrained")


def _save(fig, path):
    if path is not None:
        # no path simplification: it would drop isolated spikes of a few samples (e.g. an
        # error burst at a friction reversal), which are exactly what a reader must see;
        # saved atomically, in the formats and dpi of outputs.figure_options
        with matplotlib.rc_context({"path.simplify": False}):
            save_figure(fig, path)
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
        PNG to write.
    """
    fig = _figure((11, 4.6))
    ax_log, ax_lin = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2.2, 1]})
    styles = _styles(results)
    series = []
    for st, r in zip(styles, results, strict=True):
        y = signal(r)
        ay = _positive(y)
        series.append((r.t, ay))
        ax_log.semilogy(r.t, ay, **st.trace(0.8))
        m = r.t <= _TRANSIENT
        ax_lin.plot(r.t[m], y[m], **st.trace(1.3))
    w0, w1 = results[0].window
    window = ax_log.axvspan(w0, w1, color="0.93", zorder=0, label="RMS window")
    _set_log_floor(ax_log, series, (w0, w1))
    ax_log.set(xlabel="time [s]", ylabel=f"|error| [{unit}] (log)")
    ax_log.grid(True, which="major", alpha=0.4)
    ax_lin.set(xlabel="time [s]", ylabel=f"error [{unit}]")
    # on the right: the axis's 1e-3 multiplier sits on the left of the same line
    ax_lin.set_title(f"first {_TRANSIENT:g} s", fontsize=9, loc="right")
    ax_lin.grid(True, alpha=0.4)
    ax_lin.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    fig.suptitle(title)
    _legend(fig, styles, [window])
    return _save(fig, path)


def path_figure(results: Sequence, title: str = "End-effector path", path=None):
    """Desired and actual end-effector paths in the plane, with a zoom on the start."""
    fig = _figure((11, 5.4))
    ax, axz = fig.subplots(1, 2)
    ref = results[0].x_ref
    for a in (ax, axz):
        a.plot(ref[:, 0], ref[:, 1], label="desired", zorder=6, **_DESIRED)
    styles = _styles(results)
    for st, r in zip(styles, results, strict=True):
        for a in (ax, axz):
            a.plot(r.x[:, 0], r.x[:, 1], **st.trace(1.1))
    ax.set(xlabel="X [m]", ylabel="Y [m]", title="whole run", aspect="equal")
    # zoom around the starting point, where the transients are
    x0 = ref[0]
    m = results[0].t <= 0.5
    span = max(2e-3, max(float(np.max(np.abs(r.x[m] - r.x_ref[m]))) for r in results) * 3)
    axz.set(xlim=(x0[0] - span, x0[0] + span), ylim=(x0[1] - span, x0[1] + 3 * span),
            xlabel="X [m]", ylabel="Y [m]", title="zoom on the start (t ≤ 0.5 s)")
    axz.ticklabel_format(useOffset=False)
    for a in (ax, axz):
        a.grid(True, alpha=0.4)
        a.title.set_fontsize(9)
    fig.suptitle(title)
    _legend(fig, styles, [Line2D([], [], label="desired", **_DESIRED)])
    return _save(fig, path)


def path_figure_3d(results: Sequence, title: str = "End-effector path", path=None):
    """A 3-D path as three projections (x–y, x–z, y–z) plus ``|x_ref − x|`` over time (log)."""
    fig = _figure((16, 4.8))
    axes = fig.subplots(1, 4)
    ref = results[0].x_ref
    labels = results[0].task_labels
    styles = _styles(results)
    for a, (i, j) in zip(axes[:3], ((0, 1), (0, 2), (1, 2)), strict=True):
        a.plot(ref[:, i], ref[:, j], zorder=6, **_DESIRED)
        for st, r in zip(styles, results, strict=True):
            a.plot(r.x[:, i], r.x[:, j], **st.trace(1.0))
        a.set(xlabel=f"{labels[i]} [m]", ylabel=f"{labels[j]} [m]")
        a.set_aspect("equal", adjustable="datalim")  # a flat path keeps a readable panel
        a.grid(True, alpha=0.4)
        a.ticklabel_format(useOffset=False)
    series = []
    for st, r in zip(styles, results, strict=True):
        err = _positive(np.linalg.norm(r.x_ref - r.x, axis=1))
        series.append((r.t, err))
        axes[3].semilogy(r.t, err, **st.trace(0.8))
    _set_log_floor(axes[3], series, results[0].window)
    axes[3].set(xlabel="time [s]", ylabel="|x_ref − x| [m] (log)", title="position error")
    axes[3].title.set_fontsize(9)
    axes[3].grid(True, alpha=0.4)
    fig.suptitle(title)
    _legend(fig, styles, [Line2D([], [], label="desired", **_DESIRED)])
    return _save(fig, path)


def _zoom_window(t: np.ndarray) -> tuple[float, float]:
    """The paper's 50 ms at t = 7 s, or 50 ms from the middle of a shorter run."""
    width = _ZOOM[1] - _ZOOM[0]
    if t[-1] >= _ZOOM[1]:
        return _ZOOM
    t0 = float(t[0] + 0.5 * (t[-1] - t[0]))
    return t0, min(t0 + width, float(t[-1]))


def torque_figure(results: Sequence, title: str = "Control torques", path=None):
    """Torque of every joint, one row each: the whole run, and a zoom of 50 ms beside it."""
    n = results[0].n
    styles = _styles(results)
    z0, z1 = _zoom_window(results[0].t)
    row_h = 3.0 if n <= 3 else 1.75
    fig = _figure((12, row_h * n + 0.9))
    grid = fig.subplots(n, 2, squeeze=False, sharex="col", gridspec_kw={"width_ratios": [2.6, 1]})
    small = n > 3
    for i in range(n):
        ax, axz = grid[i]
        for st, r in zip(styles, results, strict=True):
            ax.plot(r.t, r.tau[:, i], **st.kw())
            m = (r.t >= z0 - 1e-12) & (r.t <= z1 + 1e-12)
            # in the zoom every law is a readable line: the switching ones included
            axz.plot(r.t[m], r.tau[m, i], color=st.color, ls=st.linestyle,
                     lw=max(st.lw * 0.7, 1.1), zorder=st.zorder)
        ax.set_ylabel(f"τ{i + 1} [N·m]", fontsize=8 if small else 10)
        axz.set_ylabel(f"zoom τ{i + 1} [N·m]", fontsize=8)
        for a in (ax, axz):
            a.grid(True, alpha=0.4)
            if small:
                a.tick_params(labelsize=7)
    sw = [st.label for st in styles if st.switching]
    # the switching bands overlap in the whole-run view; the title says where they part
    grid[0, 0].set_title("whole run" + (f"; switching laws ({', '.join(sw)}) translucent "
                                        "underneath, apart in the zoom" if sw else ""), fontsize=9)
    grid[0, 1].set_title(f"zoom {z0:g}–{z1:g} s", fontsize=9)
    for a in grid[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(title)
    _legend(fig, styles)
    return _save(fig, path)


#: The eight figures of a paper case, in the paper's order (file ``figNN_case<c>_<name>``).
PAPER_FIGURES = ("path", "error_x", "error_y", "error_q1", "error_q2", "error_dq1", "error_dq2",
                 "torque")


def paper_figure_stems(case: int) -> list[str]:
    """File names, without suffix, of :func:`paper_figures` for ``case`` (1: fig03…, 2:
    fig11…)."""
    first = 3 if case == 1 else 11
    return [f"fig{first + k:02d}_case{case}_{name}" for k, name in enumerate(PAPER_FIGURES)]


def paper_figures(results: Sequence, case: int, out_dir: Path, tag: str = "") -> list[Path]:
    """The eight figures of one case, numbered as in the paper (3–10 or 11–18).

    ``tag`` is appended to the case in every title (e.g. ``" (realistic)"``).
    """
    out_dir = Path(out_dir)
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
    for stem, (_, make) in zip(paper_figure_stems(case), specs, strict=True):
        p = out_dir / f"{stem}.png"
        make(p)
        paths.append(p)
    return paths


def plot_comparison(results: Sequence, path=None, title: str | None = None):
    """n-joint overview: one row per joint with ``|e_i|``, ``|ė_i|`` (log) and ``τ_i``.

    Scales to 6- and 7-joint arms as a grid of small panels.
    """
    n = results[0].n
    styles = _styles(results)
    fig = _figure((13, 1.9 * n + 1.3))
    axes = fig.subplots(n, 3, squeeze=False, sharex=True)
    window = results[0].window
    for i in range(n):
        pos, vel = [], []
        for st, r in zip(styles, results, strict=True):
            e, de = _positive(r.e[:, i]), _positive(r.de[:, i])
            pos.append((r.t, e))
            vel.append((r.t, de))
            axes[i, 0].semilogy(r.t, e, **st.trace(0.7))
            axes[i, 1].semilogy(r.t, de, **st.trace(0.7))
            axes[i, 2].plot(r.t, r.tau[:, i], **st.kw())
        _set_log_floor(axes[i, 0], pos, window)
        _set_log_floor(axes[i, 1], vel, window)
        axes[i, 0].set_ylabel(f"|e{i + 1}| [rad]", fontsize=8)
        axes[i, 1].set_ylabel(f"|ė{i + 1}| [rad/s]", fontsize=8)
        axes[i, 2].set_ylabel(f"τ{i + 1} [N·m]", fontsize=8)
        for a in axes[i]:
            a.grid(True, alpha=0.4)
            a.tick_params(labelsize=7)
    axes[0, 0].set_title("position error (log)", fontsize=9)
    axes[0, 1].set_title("velocity error (log)", fontsize=9)
    axes[0, 2].set_title("torque", fontsize=9)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    _legend(fig, styles)
    return _save(fig, path)


def metric_unit(name: str) -> str:
    """Unit of a ``metrics.csv`` column: ``e_<axis>`` m, ``e_<joint>`` rad, ``ev_<joint>`` rad/s,
    torques N·m (a prismatic joint's errors are in m and m/s: pass ``units`` where it matters)."""
    if name.startswith("ev_"):
        return "rad/s"
    if name.startswith("e_"):
        return "rad" if name[2:].isdigit() else "m"
    if name.startswith("tau") or name.startswith("tv_tau"):
        return "N·m"
    return ""


_METRIC_NAMES = {"tau_max": "peak |τ|", "tv_tau": "total variation of τ"}
#: A white rim keeps the median line visible over points of any colour, black included.
_HALO = [patheffects.withStroke(linewidth=4.0, foreground="white")]


def _spans_decades(vals: Sequence[np.ndarray]) -> bool:
    """Whether values spread over more than a decade and a half (then a log axis reads best)."""
    v = np.concatenate([np.asarray(x, dtype=float) for x in vals]) if vals else np.empty(0)
    v = v[np.isfinite(v) & (v > 0.0)]
    return bool(v.size) and float(v.max() / v.min()) > 10.0 ** 1.5


def montecarlo_figure(data: dict, metrics: Sequence[str], path=None, title: str | None = None,
                      counts: Mapping[str, Mapping[str, int]] | None = None,
                      units: Mapping[str, str] | None = None):
    """Distributions of Monte Carlo metrics: one panel per metric, one box per controller.

    Every run is a point (jittered sideways, so a bimodal outcome shows as two clouds) over a box
    of its quartiles, with the median as a black line and whiskers at the 5th and 95th
    percentiles.

    Parameters
    ----------
    data : dict
        ``{controller: {metric: ndarray of values over the successful runs}}``.
    metrics : sequence of str
        Metric names, one panel each; a log axis where the values span more than a decade and a
        half.
    path : str or Path, optional
        PNG to write.
    title : str, optional
        Figure title.
    counts : mapping, optional
        ``{controller: {status: runs}}`` with the statuses of docs/status.md (``ok``, ``lost``,
        ``diverged``, ``error``). ``data`` holds the runs that finished (``ok`` and ``lost``);
        the counts under each controller's name say how many of them were ``lost``, and how
        many ``diverged`` or ``error`` runs have no point (they have no metric values).
    units : mapping, optional
        Units by metric name, where :func:`metric_unit`'s guess is wrong.
    """
    labels = list(data)
    styles = law_styles(labels)
    counts = {lab: dict(c) for lab, c in (counts or {}).items()}

    def tick(lab: str) -> str:
        c = counts.get(lab, {})
        parts = [f"{c[s]} {s}" for s in ("lost", "diverged", "error") if c.get(s)]
        return f"{lab}\n({', '.join(parts)})" if parts else lab

    units = dict(units or {})
    k = len(metrics)
    ncol = min(k, 4)
    nrow = (k + ncol - 1) // ncol
    fig = _figure((3.5 * ncol + 0.6, 3.6 * nrow + 0.5))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    rng = np.random.default_rng(0)  # fixed jitter: the same campaign draws the same figure
    ticks = [tick(lab) for lab in labels]
    for ax, m in zip(axes.ravel(), metrics, strict=False):
        vals = []
        for lab in labels:
            v = np.asarray(data[lab][m], dtype=float)
            vals.append(v[np.isfinite(v) & (v > 0.0)])
        keep = [i for i, v in enumerate(vals) if len(v)]
        if keep:
            bp = ax.boxplot([vals[i] for i in keep], positions=[i + 1 for i in keep],
                            whis=(5, 95), showfliers=False, patch_artist=True, widths=0.6,
                            medianprops={"color": "black", "lw": 2.2, "zorder": 4,
                                         "path_effects": _HALO},
                            boxprops={"lw": 1.0}, zorder=2)
            for patch, i in zip(bp["boxes"], keep, strict=True):
                patch.set_facecolor(styles[i].color)
                patch.set_alpha(0.25)
            for i in keep:
                x = i + 1 + rng.uniform(-0.2, 0.2, len(vals[i]))
                ax.scatter(x, vals[i], s=9, color=styles[i].color, alpha=0.75, lw=0.3,
                           edgecolors="white", zorder=3)
        ax.set_xticks(range(1, len(labels) + 1), ticks, fontsize=8)
        ax.set_xlim(0.4, len(labels) + 0.6)
        if _spans_decades(vals):
            ax.set_yscale("log")
        unit = units.get(m, metric_unit(m))
        name = _METRIC_NAMES.get(m, f"RMS {m}")
        ax.set_ylabel(f"{name} [{unit}]" if unit else name, fontsize=9)
        ax.set_title(m, fontsize=10)
        ax.set_xlabel("controller", fontsize=8)
        ax.grid(True, which="major", axis="y", alpha=0.4)
    for ax in axes.ravel()[k:]:
        ax.set_visible(False)
    note = ("points: every ok and lost run; box: quartiles; black line: median; "
            "whiskers: 5-95 %")
    missing = {s: sum(c.get(s, 0) for c in counts.values()) for s in ("diverged", "error")}
    if any(missing.values()):
        note += "; not shown: " + ", ".join(f"{v} {s}" for s, v in missing.items() if v)
    fig.suptitle(f"{title}\n{note}" if title else note, fontsize=10)
    return _save(fig, path)
