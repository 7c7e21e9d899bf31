"""Figures drawn in a background process while the main process computes.

Matplotlib draws the paper's sixteen figures in about 9 s of CPU, as long as the runs and the
one-time compile together. On a machine with a second core, :class:`FigureWorker` draws them in
a second Python process (``python -m smcarm.outputs.background``) while the main process goes
on with the next runs. Only the main process writes files: the worker renders each figure to
bytes (:func:`~smcarm.outputs.folders.rendered_figures`), and :meth:`FigureWorker.write` writes
them with :func:`~smcarm.outputs.folders.write_bytes_atomic`, so the output folder's manifest
and its checks see every figure, as if it had been drawn in place. A worker that cannot start
or dies leaves the drawing to the main process; the figures are the same bytes either way.

Why a plain subprocess and not a ``multiprocessing`` pool: a spawned pool worker imports the
caller's ``__main__`` again, so a user's script that calls :func:`smcarm.studies.compare.
reproduce` without an ``if __name__ == "__main__"`` guard would run itself twice. The worker
here imports only smcarm. Tasks and results travel as length-prefixed pickles over its pipes
(a task is sent by a feeder thread, so the main process never waits for the worker to read).
"""

from __future__ import annotations

import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from smcarm.outputs.folders import (
    figure_options,
    figure_settings,
    rendered_figures,
    write_bytes_atomic,
)

_HEAD = struct.Struct("<Q")


def _render(fn: Callable, formats: tuple[str, ...], dpi: int, args: tuple
            ) -> tuple[list[Path], list[tuple[Path, bytes]]]:
    """``fn(*args)`` with the given figure options, its files rendered, not written:
    ``(paths fn returned, [(path, bytes), ...])``."""
    with figure_options(formats, dpi), rendered_figures() as files:
        paths = fn(*args)
    return list(paths), files


def _send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEAD.pack(len(data)))
    stream.write(data)
    stream.flush()


def _receive(stream):
    head = stream.read(_HEAD.size)
    if len(head) < _HEAD.size:
        raise EOFError("the figure worker ended")
    size = _HEAD.unpack(head)[0]
    data = stream.read(size)
    if len(data) < size:
        raise EOFError("the figure worker ended")
    return pickle.loads(data)


@dataclass
class Drawing:
    """Figures being drawn: what to draw, and its place in the worker's queue (None: in
    place)."""

    fn: Callable
    args: tuple
    settings: tuple[tuple[str, ...], int]
    ticket: int | None


class FigureWorker:
    """A background process that draws figures (a context manager; see the module).

    Parameters
    ----------
    enabled : bool, optional
        Use a process (default: when the machine has more than one core).
    """

    def __init__(self, enabled: bool | None = None):
        self._proc: subprocess.Popen | None = None
        self._tasks: queue.Queue = queue.Queue()
        self._sent = self._received = 0
        self._results: dict[int, tuple] = {}
        if not (enabled if enabled is not None else (os.cpu_count() or 1) > 1):
            return
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "smcarm.outputs.background", str(os.getpid())],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        except OSError:  # no processes here (a sandbox): draw in place
            return
        threading.Thread(target=self._feed, args=(self._proc.stdin,), daemon=True).start()

    def _feed(self, stdin) -> None:
        while (data := self._tasks.get()) is not None:
            try:
                stdin.write(data)
                stdin.flush()
            except (OSError, ValueError):  # the worker is gone; write() notices it
                return
        try:
            stdin.close()
        except OSError:
            pass

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the worker (figures not yet written are dropped)."""
        proc, self._proc = self._proc, None
        if proc is not None:
            self._tasks.put(None)
            proc.kill()
            proc.wait()
            proc.stdout.close()

    def draw(self, fn: Callable, *args, here: bool = False) -> Drawing:
        """Start ``fn(*args)`` (a module-level function that saves figures with
        :func:`~smcarm.outputs.folders.save_figure` and returns their paths) in the worker,
        with the current :func:`~smcarm.outputs.folders.figure_options`; ``here``: draw it in
        this process instead, at :meth:`write` (the last figures of a command, which would
        otherwise wait for the worker to finish the earlier ones)."""
        settings = figure_settings()
        ticket = None
        if self._proc is not None and not here:
            data = pickle.dumps((fn, settings, args), protocol=pickle.HIGHEST_PROTOCOL)
            self._tasks.put(_HEAD.pack(len(data)) + data)
            ticket, self._sent = self._sent, self._sent + 1
        return Drawing(fn, args, settings, ticket)

    def _result(self, ticket: int):
        """The worker's answer to task ``ticket`` (answers come in order), or None when the
        worker is gone."""
        while ticket not in self._results and self._proc is not None:
            try:
                self._results[self._received] = _receive(self._proc.stdout)
                self._received += 1
            except (EOFError, OSError, pickle.UnpicklingError):
                self.close()
        return self._results.pop(ticket, None)

    def write(self, drawing: Drawing) -> list[Path]:
        """Wait for ``drawing``, write its files in this process and return its paths."""
        answer = self._result(drawing.ticket) if drawing.ticket is not None else None
        if answer is None:  # in place: no worker, or it died (killed, out of memory)
            paths, files = _render(drawing.fn, *drawing.settings, drawing.args)
        elif answer[0] == "error":
            raise answer[1]
        else:
            paths, files = answer[1]
        for path, data in files:
            write_bytes_atomic(path, data)
        return paths


def _serve(parent: int) -> None:
    """The worker: draw each task read from stdin, answer on stdout, until stdin closes."""
    from smcarm._procs import die_with_parent

    die_with_parent(parent)
    import smcarm.outputs.figures  # noqa: F401 - Matplotlib loads now, while the caller computes

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing a figure prints may reach the answer pipe
    while True:
        try:
            fn, settings, args = _receive(stdin)
        except EOFError:
            return
        try:
            answer = ("ok", _render(fn, *settings, args))
        except Exception as err:  # noqa: BLE001 - raised again in the main process
            answer = ("error", err)
        _send(stdout, answer)


if __name__ == "__main__":
    _serve(int(sys.argv[1]))
