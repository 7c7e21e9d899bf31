"""Figures drawn in a background process while the main process computes.

Matplotlib draws the paper's sixteen figures in about 9 s of CPU, as long as the runs and the
one-time compile together. On a machine with a second core, :class:`FigureWorker` draws them in
one spawned process while the main process goes on with the next runs. Only the main process
writes files: the worker renders each figure to bytes (:func:`~smcarm.outputs.folders.
rendered_figures`), and :meth:`FigureWorker.write` writes them with
:func:`~smcarm.outputs.folders.write_bytes_atomic`, so the output folder's manifest and its
checks see every figure, as if it had been drawn in place. A worker that cannot start or dies
leaves the drawing to the main process; the figures are the same bytes either way.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from smcarm.outputs.folders import (
    figure_options,
    figure_settings,
    rendered_figures,
    write_bytes_atomic,
)


def _init(parent: int) -> None:
    """Worker initializer: end with the main process, and import Matplotlib and the figure
    code now, while the main process compiles."""
    from smcarm._procs import die_with_parent

    die_with_parent(parent)
    import smcarm.outputs.figures  # noqa: F401


def _render(fn: Callable, formats: tuple[str, ...], dpi: int, args: tuple
            ) -> tuple[list[Path], list[tuple[Path, bytes]]]:
    """``fn(*args)`` with the main process's figure options, its files rendered, not written:
    ``(paths fn returned, [(path, bytes), ...])``."""
    with figure_options(formats, dpi), rendered_figures() as files:
        paths = fn(*args)
    return list(paths), files


@dataclass
class Drawing:
    """Figures being drawn: what to draw, and the worker's future (None: draw in place)."""

    fn: Callable
    args: tuple
    settings: tuple[tuple[str, ...], int]
    future: Future | None


class FigureWorker:
    """One background process that draws figures (a context manager; see the module).

    Parameters
    ----------
    enabled : bool, optional
        Use a process (default: when the machine has more than one core).
    """

    def __init__(self, enabled: bool | None = None):
        self._pool: ProcessPoolExecutor | None = None
        if enabled if enabled is not None else (os.cpu_count() or 1) > 1:
            try:
                self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                                                 initializer=_init, initargs=(os.getpid(),))
                self._pool.submit(int)  # start it now: it imports while the caller computes
            except (OSError, RuntimeError):  # no processes here (a sandbox, a frozen app)
                self._pool = None

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the worker (figures not yet written are dropped)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def draw(self, fn: Callable, *args) -> Drawing:
        """Start ``fn(*args)`` (a function that saves figures with
        :func:`~smcarm.outputs.folders.save_figure` and returns their paths) in the worker,
        with the current :func:`~smcarm.outputs.folders.figure_options`."""
        settings = figure_settings()
        future = None
        if self._pool is not None:
            try:
                future = self._pool.submit(_render, fn, *settings, args)
            except (BrokenProcessPool, RuntimeError):
                self._pool = None
        return Drawing(fn, args, settings, future)

    def write(self, drawing: Drawing) -> list[Path]:
        """Wait for ``drawing``, write its files in this process and return its paths."""
        out = None
        if drawing.future is not None:
            try:
                out = drawing.future.result()
            except BrokenProcessPool:  # the worker died (killed, out of memory): draw here
                self._pool = None
        if out is None:
            out = _render(drawing.fn, *drawing.settings, drawing.args)
        paths, files = out
        for path, data in files:
            write_bytes_atomic(path, data)
        return paths
