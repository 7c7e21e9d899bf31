"""Silencing C/C++ libraries that print to the process's stdout and stderr.

urdfdom (inside Pinocchio's URDF parser) writes its diagnostics straight to file descriptors 1
and 2, past Python's ``sys.stdout``; they would appear beside smcarm's own one-line message.
:func:`captured_fds` points both descriptors at a temporary file for the duration of a call and
hands back what was written, so the caller can fold the useful line into its own error.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator


@contextlib.contextmanager
def captured_fds() -> Iterator[list[str]]:
    """Redirect fds 1 and 2 to a temporary file inside the block.

    Yields a list that, after the block, holds the captured text as its one element (the block
    may raise; the descriptors are restored either way).
    """
    out: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no descriptors to redirect (closed): nothing can leak either
        yield out
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            yield out
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            out.append(tmp.read(1 << 16).decode("utf-8", "replace"))


def first_error_line(text: str) -> str:
    """The first line of a library's console output worth quoting (urdfdom: ``Error: ...``)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for ln in lines:
        if ln.lower().startswith("error:"):
            return ln[6:].strip()
    return lines[0] if lines else ""
