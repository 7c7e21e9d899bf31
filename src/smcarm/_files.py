"""Reading a user's file safely: regular files only, under a size cap, never blocking.

Every reader of a file a user hands smcarm (a scenario, a saved result) goes through
:func:`read_regular`, so that a FIFO, a device such as ``/dev/zero`` or a huge file gives one line
naming the file instead of a hang or an out-of-memory kill.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from smcarm.errors import SmcarmError


def _size(n: int) -> str:
    return f"{n} bytes ({n / (1 << 20):.3g} MiB)" if n >= 1 << 20 else f"{n} bytes"


def read_regular(path: Path | str, max_bytes: int, what: str,
                 error: type[Exception] = SmcarmError, label: str | None = None) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes``.

    Parameters
    ----------
    path : path-like
        The file.
    max_bytes : int
        Largest size accepted.
    what : str
        What the file should be, for messages ("a scenario file (TOML)").
    error : exception type
        Raised with one line (``error(message, label)`` when ``error`` takes a source, as
        :class:`~smcarm.errors.ScenarioError` does, else ``error(f"{label}: {message}")``).
    label : str, optional
        How the file is named in messages (default: the path).

    Raises
    ------
    error
        Missing, a directory, not a regular file (FIFO, device, socket), over ``max_bytes``, or
        unreadable. FIFOs and devices are refused before they are read, and the open itself
        cannot block (``O_NONBLOCK``), should the path be swapped after the check.
    """
    label = str(path) if label is None else label

    def fail(msg: str):
        from smcarm.errors import ScenarioError

        if issubclass(error, ScenarioError):
            return error(msg, label)
        return error(f"{label}: {msg}")

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise fail("file not found") from None
    except OSError as err:
        raise fail(f"cannot read file ({err.strerror or err})") from None
    if stat.S_ISDIR(st.st_mode):
        raise fail(f"is a directory, expected {what}")
    if not stat.S_ISREG(st.st_mode):
        raise fail(f"not a regular file (a device, FIFO or socket); expected {what}")
    if st.st_size > max_bytes:
        raise fail(f"file is {_size(st.st_size)}; {what} is limited to {_size(max_bytes)}")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise fail(f"not a regular file; expected {what}")
            # read what the file holds (a cap far above its size allocates nothing), then on
            # in steps should it have grown since the stat, until EOF or past the cap
            parts, n = [], 0
            step = min(max_bytes, st.st_size) + 1
            while n <= max_bytes:
                chunk = fh.read(min(step, max_bytes + 1 - n))
                if not chunk:
                    break
                parts.append(chunk)
                n += len(chunk)
                step = 1 << 20
            data = b"".join(parts)
    except OSError as err:
        raise fail(f"cannot read file ({err.strerror or err})") from None
    if len(data) > max_bytes:
        raise fail(f"file is over {_size(max_bytes)}, the limit of {what}")
    return data
