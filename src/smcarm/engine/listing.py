"""The cache's listing and clearing (``smcarm cache``, ``smcarm cache --clear``).

Both go by the cache's own index (:data:`~smcarm.engine.integrity.INDEX_FILE`): only the
modules smcarm wrote, with Numba's entries and the checksums of each, are listed and deleted.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

from smcarm.engine.estimates import _COMPILE_FILE
from smcarm.engine.integrity import (
    _INDEXED,
    _LOADED,
    _SUMS_SUFFIX,
    INDEX_FILE,
    _entries,
    _write_atomic,
    cache_dir,
    read_index,
)

_PREFIXES = ("smcarm_loop_", "smcarm_obs_", "smcarm_law_")


def _numba_dir_of(py_file: Path) -> Path:
    """Where Numba keeps the compiled code of functions defined in ``py_file`` (its own
    locators, in its own order: ``$NUMBA_CACHE_DIR``, else the file's ``__pycache__``)."""
    from smcarm._numba import cache_dir_of

    return cache_dir_of(py_file)


_WHAT = {"loop": re.compile(r"^from (\S+) import \S+ as M_k$", re.M),
         "law": re.compile(r"the kernels of law (\S+),"),
         "observer": re.compile(r"smcarm\.laws\.observers: (\S+ \+ \S+);")}


def _what(py: Path, kind: str) -> str:
    """What a generated module compiles, from its text: the model kind's module of a loop
    (``planar2r``, ``rbd``), the label of a law, the law + observer pair; ``?`` if unreadable."""
    try:
        head = py.read_text(encoding="utf-8", errors="replace")[:4000]
    except OSError:
        return "?"
    m = _WHAT[kind].search(head)
    if m is None:
        return "?"
    return m.group(1).rpartition(".")[2] if kind == "loop" else m.group(1)


def cache_entries() -> list[dict]:
    """The compiled modules in :func:`cache_dir`: one dict per generated module with its
    ``name``, ``kind`` (``loop``, ``law`` or ``observer``), ``what`` (the model kind of a loop,
    the law of a law module, the law + observer of an observer module), ``files`` (the module
    and Numba's entries) and ``bytes``."""
    d = cache_dir()
    out = []
    if not d.is_dir():
        return out
    for name in sorted(read_index(d)):  # only what the cache wrote: not what merely matches
        py = d / f"{name}.py"
        nb = _numba_dir_of(py)
        files = [p for p in (py,) if p.is_file()] + _entries(nb, name) + [
            p for p in (nb / f"{name}{_SUMS_SUFFIX}",) if p.is_file()]
        if not files:
            continue  # listed, but deleted by hand
        kind = ("loop" if name.startswith(_PREFIXES[0]) else
                "law" if name.startswith(_PREFIXES[2]) else "observer")
        out.append({"name": name, "kind": kind, "what": _what(py, kind), "files": files,
                    "bytes": sum(p.stat().st_size for p in files if p.is_file())})
    return out


class Cleared(NamedTuple):
    """What :func:`clear_cache` did: modules whose every file is gone, bytes freed, and the
    files it could not delete (path, reason)."""

    modules: int
    bytes: int
    failed: list[tuple[Path, str]]


def clear_cache() -> Cleared:
    """Delete every file of :func:`cache_entries` (the modules the cache's index lists, with
    Numba's entries and checksums of each) and the compile-time estimate; anything else in the
    folder stays, a file that merely matches a generated name included. Modules cleared whole
    leave the index; the count, the bytes and the failures are the true ones."""
    d = cache_dir()
    entries = cache_entries()
    freed, whole, failed = 0, [], []
    for e in entries:
        ok = True
        for p in e["files"]:
            try:
                size = p.stat().st_size
                p.unlink()
            except FileNotFoundError:
                continue
            except OSError as err:
                ok = False
                failed.append((p, err.strerror or str(err)))
                continue
            freed += size
        if ok:
            whole.append(e["name"])
    own = d / _COMPILE_FILE  # the compile-time estimate is smcarm's file too
    try:
        size = own.stat().st_size
        own.unlink()
        freed += size
    except FileNotFoundError:
        pass
    except OSError as err:
        failed.append((own, err.strerror or str(err)))
    left = [n for n in read_index(d) if n not in set(whole)]
    if whole:
        try:
            _write_atomic(d / INDEX_FILE, "".join(f"{n}\n" for n in left).encode())
        except OSError as err:
            failed.append((d / INDEX_FILE, err.strerror or str(err)))
    _INDEXED.clear()
    _LOADED.clear()
    return Cleared(len(whole), freed, failed)
