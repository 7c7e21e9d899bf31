"""The cache on disk: where it lives, its index, and its integrity (healing).

:func:`import_generated` writes a generated module once (atomically) into :func:`cache_dir` and
imports it under its name, as Numba's disk cache needs to re-import it; the module is named in
the cache's index (:data:`INDEX_FILE`), so that ``smcarm cache`` lists and clears only what
smcarm wrote (:mod:`smcarm.engine.listing`). The cache heals itself: a generated file whose
text is not the one it should hold is written again; the SHA-256 of each of Numba's entries is
recorded (:func:`record_sums`) and an entry whose content no longer matches is deleted before
Numba reads it (:func:`verify_entries`); after a failed call, :func:`_heal` drops entries Numba
failed to read, or switches a module whose cache cannot be written to in-memory compiling.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import types
from pathlib import Path

from smcarm.engine.keys import is_compiled

#: Every loop module loaded in this process (from disk, in memory, public, Python path), by
#: its kernels' key; a healed module leaves it.
_LOADED: dict[tuple, types.ModuleType] = {}


def cache_dir() -> Path:
    """Where generated modules live: ``$SMCARM_CACHE_DIR``, else ``$NUMBA_CACHE_DIR/smcarm``,
    else ``$XDG_CACHE_HOME/smcarm`` (``~/.cache/smcarm``)."""
    if os.environ.get("SMCARM_CACHE_DIR"):
        return Path(os.environ["SMCARM_CACHE_DIR"])
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / "smcarm"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "smcarm"


def _notice_cache(why: str) -> None:
    if why not in _NOTICED_CACHE:
        _NOTICED_CACHE.add(why)
        print(f"smcarm: notice: {why}", file=sys.stderr)


_NOTICED_CACHE: set[str] = set()


def _notice_unwritable(err: OSError) -> None:
    _notice_cache(f"the compile cache {cache_dir()} cannot be written "
                  f"({err.strerror or err}); compiling in memory, not kept")
#: Generated modules whose disk cache could not be written: compiled in memory from then on.
_IN_MEMORY: set[str] = set()
_SUMS_SUFFIX = ".sums.json"
_GENERATED: dict[str, types.ModuleType] = {}  # generated modules imported in this process


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def numba_cache_path(module: types.ModuleType) -> Path | None:
    """The folder where Numba keeps the compiled code of a generated module (its
    ``__pycache__``, or a folder under ``$NUMBA_CACHE_DIR``), from one of its dispatchers."""
    from smcarm._numba import dispatcher_cache_path

    for v in vars(module).values():
        path = dispatcher_cache_path(v) if is_compiled(v) else None
        if path is not None:
            return path
    return None


def _entries(cache_path: Path, modname: str) -> list[Path]:
    try:
        return sorted(p for p in cache_path.iterdir() if p.name.startswith(modname + ".")
                      and p.suffix in (".nbi", ".nbc"))
    except OSError:
        return []


def _stamp(p: Path) -> list:
    st = p.stat()
    return [st.st_size, st.st_mtime_ns]


def _read_sums(cache_path: Path, modname: str) -> dict:
    import json

    try:
        sums = json.loads((cache_path / f"{modname}{_SUMS_SUFFIX}").read_text())
        return sums if isinstance(sums, dict) else {}
    except (OSError, ValueError):
        return {}


def record_sums(module: types.ModuleType) -> None:
    """Remember a SHA-256 of each of the module's Numba cache files (with its size and
    mtime), so that a later process can tell a damaged file from one Numba rewrote."""
    import json

    cache_path, modname = numba_cache_path(module), module.__name__
    if cache_path is None:
        return
    sums = _read_sums(cache_path, modname)
    changed = False
    for p in _entries(cache_path, modname):
        try:
            stamp = _stamp(p)
            if sums.get(p.name, [None])[:2] != stamp:
                sums[p.name] = stamp + [hashlib.sha256(p.read_bytes()).hexdigest()]
                changed = True
        except OSError:
            continue
    if changed:
        try:
            _write_atomic(cache_path / f"{modname}{_SUMS_SUFFIX}",
                          json.dumps(sums, sort_keys=True).encode())
        except OSError:
            pass  # a cache that cannot be written keeps working, unverified


def _drop_function_entries(cache_path: Path, name: str) -> None:
    """Delete every cache file of the function whose file ``name`` is (index and data: Numba
    then compiles that function again)."""
    stem = name.split(".py", 1)[0]  # "<module>.<function>-<line>"
    for p in cache_path.glob(f"{stem}.py*"):
        if p.suffix in (".nbi", ".nbc"):
            try:
                p.unlink()
            except OSError:
                pass


def verify_entries(module: types.ModuleType) -> list[str]:
    """Delete the module's Numba cache files whose content no longer matches the SHA-256
    recorded when they were written, though their size and mtime still do (bit rot, a
    truncation or a flip that Numba would load as machine code). Returns the names dropped."""
    cache_path, modname = numba_cache_path(module), module.__name__
    if cache_path is None:
        return []
    sums = _read_sums(cache_path, modname)
    bad = []
    for p in _entries(cache_path, modname):
        rec = sums.get(p.name)
        if not (isinstance(rec, list) and len(rec) == 3):
            continue
        try:
            if _stamp(p) == rec[:2] and hashlib.sha256(p.read_bytes()).hexdigest() != rec[2]:
                bad.append(p.name)
        except OSError:
            continue
    for name in bad:
        _drop_function_entries(cache_path, name)
    return bad


def drop_entries(module: types.ModuleType) -> None:
    """Delete all of a generated module's Numba cache files (they are rebuilt)."""
    cache_path = numba_cache_path(module)
    if cache_path is not None:
        for p in _entries(cache_path, module.__name__):
            _drop_function_entries(cache_path, p.name)


def import_generated(modname: str, source: str) -> types.ModuleType:
    """Module ``modname`` with ``source``, written once into :func:`cache_dir` (atomically) and
    imported under that name, as Numba's disk cache needs to re-import it.

    The cache heals itself: a generated file whose text is not ``source`` (garbage, empty,
    truncated) is written again, and compiled entries whose checksum no longer matches are
    deleted so that Numba compiles them again; either is announced in one notice line. Raises
    ``OSError`` where the cache directory cannot be written.
    """
    d = cache_dir()
    path = d / f"{modname}.py"
    data = source.encode("utf-8")
    if modname in _IN_MEMORY:
        return _in_memory(modname, source)
    try:
        current = path.read_bytes() if path.is_file() else None
    except OSError:
        current = None
    if current != data:
        try:
            d.mkdir(parents=True, exist_ok=True)
            _write_atomic(path, data)
        except OSError as err:
            if not _unwritable(err):
                raise
            _IN_MEMORY.add(modname)
            _notice_unwritable(err)
            return _in_memory(modname, source)
    _index_add(d, modname)  # the file holds exactly the text smcarm generates: it is ours
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    spec.loader.exec_module(module)
    _GENERATED[modname] = module
    dropped = verify_entries(module)
    if current is not None and current != data:
        drop_entries(module)
        dropped.append(path.name)
    if dropped:
        _notice_cache(f"rebuilt damaged compile-cache entries of {modname} in {d} "
                      f"({', '.join(dropped[:3])}{' …' if len(dropped) > 3 else ''})")
    return module


#: The cache's own index in :func:`cache_dir`: one generated module name a line, appended when
#: :func:`import_generated` writes a module or finds one holding exactly the text it generates.
#: ``smcarm cache`` lists and clears only what it names, whatever else matches a name prefix.
INDEX_FILE = "smcarm-index.txt"
_INDEXED: set[tuple[str, str]] = set()
_NAME = re.compile(r"^smcarm_(loop|law|obs)_\w+$")  # a module name, never a path


def _index_add(d: Path, modname: str) -> None:
    """Name ``modname`` in the index of ``d`` (once; appends of a line are atomic, so processes
    that write the cache together lose none)."""
    key = (str(d), modname)
    if key in _INDEXED:
        return
    if modname not in read_index(d):
        try:
            with open(d / INDEX_FILE, "a", encoding="utf-8") as fh:
                fh.write(modname + "\n")
        except OSError:
            return  # an unwritable index: the module still works, it is only not listed
    _INDEXED.add(key)


def read_index(d: Path | None = None) -> list[str]:
    """The generated module names the index of ``d`` (default :func:`cache_dir`) lists, in
    the order first written; lines that are not such a name are ignored."""
    try:
        lines = ((d or cache_dir()) / INDEX_FILE).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return []
    return list(dict.fromkeys(x.strip() for x in lines if _NAME.match(x.strip())))


def _in_memory(modname: str, source: str) -> types.ModuleType:
    """The generated module compiled without Numba's disk cache (registered under its name,
    so that a loop importing it by name still finds it)."""
    module = types.ModuleType(modname)
    module.__file__ = f"<{modname}>"
    exec(compile(source.replace("cache=True", "cache=False"), module.__file__, "exec"),
         module.__dict__)
    sys.modules[modname] = module
    return module


def _cache_damage(err: BaseException) -> bool:
    """Whether ``err`` came out of Numba's cache loading (a corrupt index or data file)."""
    from smcarm._numba import is_cache_load_failure

    return is_cache_load_failure(err)


_DISK_FULL_ERRNOS = {28, 30, 13, 122}  # ENOSPC, EROFS, EACCES, EDQUOT


def _unwritable(err: BaseException) -> bool:
    return isinstance(err, OSError) and err.errno in _DISK_FULL_ERRNOS


_HEALED: set[str] = set()
_COUNTS: dict[str, int] = {}


def _record_all() -> None:
    """Record the checksums of every generated module's cache files that changed since the
    last record (one folder listing per module and call)."""
    for name, mod in list(_GENERATED.items()):
        path = numba_cache_path(mod)
        if path is None:
            continue
        count = len(_entries(path, name))
        if _COUNTS.get(name) != count:
            _COUNTS[name] = count
            record_sums(mod)


def _forget(module: types.ModuleType) -> None:
    for k, v in list(_LOADED.items()):
        if v is module:
            del _LOADED[k]
    sys.modules.pop(module.__name__, None)
    _GENERATED.pop(module.__name__, None)


def _heal(module: types.ModuleType, err: BaseException) -> bool:
    """After a failed call of a disk-cached module: a cache that cannot be written switches
    the module to in-memory compiling; a damaged cache entry is deleted and the module
    imported again. True when the call is worth one retry (each module heals once)."""
    name = module.__name__
    if name not in _GENERATED or name in _HEALED:
        return False
    if _unwritable(err):
        _HEALED.add(name)
        _IN_MEMORY.add(name)
        _forget(module)
        _notice_unwritable(err)
        return True
    if _cache_damage(err):
        _HEALED.add(name)
        drop_entries(module)
        _forget(module)
        _notice_cache(f"rebuilt damaged compile-cache entries of {name} in {cache_dir()} "
                      f"({type(err).__name__})")
        return True
    return False
