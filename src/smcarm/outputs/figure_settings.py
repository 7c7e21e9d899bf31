"""How figures are written: the formats and resolution a block chooses (``--format``, ``--dpi``),
and :func:`save_figure`, which every figure goes through (atomically, like every file)."""

from __future__ import annotations

import contextlib
import contextvars
import io
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

from smcarm.errors import SmcarmError
from smcarm.outputs.atomic import write_bytes_atomic

#: Formats a figure may be written in (``--format``).
FIGURE_FORMATS = ("png", "pdf", "svg")
DEFAULT_DPI = 110

_FIG_OPTIONS: contextvars.ContextVar[tuple[tuple[str, ...], int]] = contextvars.ContextVar(
    "smcarm_figure_options", default=(("png",), DEFAULT_DPI))
#: The formats a :func:`figure_options` block chose (None outside one that names formats).
_FIG_CHOSEN: contextvars.ContextVar[tuple[str, ...] | None] = contextvars.ContextVar(
    "smcarm_figure_formats_chosen", default=None)


def parse_formats(text: str) -> tuple[str, ...]:
    """``"png,pdf"`` → ``("png", "pdf")``; raises :class:`SmcarmError` on an unknown format."""
    fmts = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in text.split(",")
                               if f.strip()))
    bad = [f for f in fmts if f not in FIGURE_FORMATS]
    if not fmts or bad:
        raise SmcarmError(f"--format: expected a comma-separated list of "
                          f"{', '.join(FIGURE_FORMATS)}, got {text!r}")
    return fmts


@contextlib.contextmanager
def figure_options(formats: Sequence[str] | None = None, dpi: int | None = None) -> Iterator:
    """Default formats and resolution of every :func:`save_figure` call inside the block."""
    cur_f, cur_d = _FIG_OPTIONS.get()
    tok = _FIG_OPTIONS.set((tuple(formats) if formats else cur_f, int(dpi) if dpi else cur_d))
    chosen = _FIG_CHOSEN.set(tuple(formats) if formats else _FIG_CHOSEN.get())
    try:
        yield
    finally:
        _FIG_CHOSEN.reset(chosen)
        _FIG_OPTIONS.reset(tok)


#: Where :func:`save_figure` puts rendered files instead of writing them (see
#: :func:`rendered_figures`); None: write them.
_FIG_SINK: contextvars.ContextVar[list | None] = contextvars.ContextVar("smcarm_figure_sink",
                                                                       default=None)


@contextlib.contextmanager
def rendered_figures() -> Iterator[list[tuple[Path, bytes]]]:
    """Inside the block, :func:`save_figure` renders but does not write: it appends
    ``(path, bytes)`` to the list this yields, for another process (the one that owns the
    output folder) to write with :func:`write_bytes_atomic`."""
    sink: list[tuple[Path, bytes]] = []
    tok = _FIG_SINK.set(sink)
    try:
        yield sink
    finally:
        _FIG_SINK.reset(tok)


def figure_settings() -> tuple[tuple[str, ...], int]:
    """The formats and dpi :func:`save_figure` uses here (those of the enclosing
    :func:`figure_options`), to hand to another process."""
    return _FIG_OPTIONS.get()


def figure_formats(chosen: bool = False) -> tuple[str, ...] | None:
    """The formats :func:`save_figure` writes by default (those of :func:`figure_options`);
    with ``chosen``, only those an enclosing :func:`figure_options` block named (else None)."""
    return _FIG_CHOSEN.get() if chosen else _FIG_OPTIONS.get()[0]


def figure_files(stems: Iterable[str]) -> list[str]:
    """Every file :func:`save_figure` writes for each of ``stems`` (names without suffix), in
    the current formats: what a command claims before it runs."""
    return [f"{stem}.{fmt}" for stem in stems for fmt in figure_formats()]


def figure_suffix() -> str:
    """Suffix of the first format :func:`save_figure` writes by default (for links to it)."""
    return "." + _FIG_OPTIONS.get()[0][0]


def save_figure(fig, path: str | Path, formats: Sequence[str] | None = None,
                dpi: int | None = None) -> list[Path]:
    """Save a Matplotlib figure atomically in each format; return the files written.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path
        Target file; its suffix is replaced by each format's (``fig.png`` → ``fig.pdf``).
    formats : sequence of str, optional
        Among ``png``, ``pdf``, ``svg`` (default: those of :func:`figure_options`, else png).
    dpi : int, optional
        Resolution of raster formats (default: that of :func:`figure_options`, else 110).
    """
    import matplotlib

    dflt_f, dflt_d = _FIG_OPTIONS.get()
    path = Path(path)
    written = []
    for fmt in formats or dflt_f:
        target = path.with_suffix(f".{fmt}")
        buf = io.BytesIO()
        # no path simplification: it would drop isolated spikes of a few samples (e.g. an
        # error burst at a friction reversal), which are exactly what a reader must see
        with matplotlib.rc_context({"path.simplify": False, "svg.hashsalt": "smcarm"}):
            fig.savefig(buf, format=fmt, dpi=dpi or dflt_d,
                        metadata={"Date": None} if fmt in ("pdf", "svg") else None)
        sink = _FIG_SINK.get()
        if sink is None:
            written.append(write_bytes_atomic(target, buf.getvalue()))
        else:  # rendered for another process to write (rendered_figures)
            sink.append((target, buf.getvalue()))
            written.append(target)
    return written
