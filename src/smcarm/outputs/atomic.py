"""Every file smcarm writes, written whole: a uniquely named temporary sibling, ``fsync``, then
``os.replace``, so a crash, a kill or Ctrl-C leaves either the old file or the new one.

A write is first checked against, and recorded in, the output folders open around it
(:mod:`smcarm.outputs.manifest` pushes them on :data:`ACTIVE`), so a file that exists is always
listed, even after a kill between the two.
"""

from __future__ import annotations

import contextvars
import os
import uuid
from pathlib import Path

_TMP_TAG = ".smcarm-tmp"


def tmp_name(path: Path) -> Path:
    """A temporary sibling of ``path`` that no other writer can pick (pid + random)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}{_TMP_TAG}")


#: Outputs whose ``<name>.tmp`` an earlier smcarm version used as its temporary file.
_LEGACY_TMP = {"campaign.json", "runs.csv", "summary.csv", "metrics.csv", "report.md"}


def is_tmp(path: Path) -> bool:
    """Whether ``path`` is a temporary file left by an interrupted atomic write of smcarm's
    (a user's own ``*.tmp`` files are not)."""
    n = path.name
    return (n.startswith(".") and n.endswith(_TMP_TAG)) or (n.endswith(".tmp")
                                                            and n[:-4] in _LEGACY_TMP)


def _fsync_dir(folder: Path) -> None:
    # the rename itself must reach the disk too; not possible on every platform
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary sibling, fsync and rename.

    Inside an open output folder (:func:`~smcarm.outputs.manifest.output_folder`) the file is
    first checked (inside the folder, not through a link leading out, not a file smcarm did not
    write, not the input being run) and recorded in the folder's manifest, then written; so a
    file that exists is always listed, even after a kill between the two.
    """
    path = Path(path)
    record(path)
    write_raw(path, data)
    _fsync_dir(path.parent)
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file (UTF-8) atomically: a crash never leaves half a file."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_raw(path: Path, data: bytes | str) -> None:
    """Atomic write that is not itself recorded (the manifest, and under every recorded write):
    a temporary sibling (created new, never through a link), fsync, rename."""
    tmp = tmp_name(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0),
                     0o666)
        with open(fd, "wb") as fh:
            fh.write(data.encode("utf-8") if isinstance(data, str) else data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


#: The manifests of the output folders open around this point, innermost last
#: (:class:`smcarm.outputs.manifest.Manifest`; each has ``add(path)``).
ACTIVE: contextvars.ContextVar[tuple] = contextvars.ContextVar("smcarm_manifests", default=())


def record(path: Path) -> None:
    """Check ``path`` against, and add it to, the manifests of the output folders open around
    this call (raises :class:`~smcarm.outputs.manifest.OutputExistsError` for a write smcarm
    must not do)."""
    for m in ACTIVE.get():
        m.add(Path(path))
