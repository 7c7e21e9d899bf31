"""Every use of Numba's internals in smcarm, behind one version guard.

The engine relies on a few things that are not Numba's public API: the layout of the struct
behind a first-class function (``FunctionType``: three ``void*`` slots, the last the address in
Numba's own calling convention), the address of a compile result's function, the ``_nrt`` option
(a law kernel compiled without reference counting), and the disk cache's classes and attributes
(where an entry lives, what its files are called, how it is loaded and saved). They are all here;
the rest of smcarm calls the functions of this module.

:func:`problem` checks each of them against the installed Numba, once per process: ``None`` when
all are as the engine was tested on (:data:`TESTED`, inside :data:`SUPPORTED`, the range
``pyproject.toml`` pins), else one line naming the first that differs. Where it is not None the
engine runs the compiled-but-slower public path (:mod:`smcarm.engine.cache`: the law's
dispatchers passed into a loop compiled in memory) and :func:`cached_jit` gives plain
``njit(cache=True)`` dispatchers, with one notice instead of a failure.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path

import numba
from numba import njit, types

try:  # the internals themselves: a release that moves them leaves the names None
    from llvmlite import ir
    from numba.core import caching, cgutils, codegen, cpu, funcdesc
    from numba.core.compiler import CR_FIELDS
    from numba.core.datamodel import default_manager
    from numba.experimental import function_type as _function_type  # noqa: F401 (its models)
    from numba.extending import intrinsic
    _IMPORT_ERROR = None
except ImportError as _err:  # pragma: no cover - exercised only by another Numba
    ir = caching = cgutils = codegen = cpu = funcdesc = None
    CR_FIELDS = default_manager = intrinsic = None
    _IMPORT_ERROR = f"{type(_err).__name__}: {_err}"

#: The Numba release every check below was verified on (the installed one when written).
TESTED = "0.68.1"
#: ``[low, high)`` (major, minor) of the Numba releases pinned in ``pyproject.toml``.
SUPPORTED = ((0, 59), (0, 69))
#: The slots of a first-class function's struct, in order, each a ``void*``.
FUNCTION_SLOTS = ("c_addr", "py_addr", "jit_addr")
#: Options of a law kernel compiled without reference counting (see
#: :func:`smcarm.engine.cache.law_addresses`).
LEAN = {"_nrt": False}


def _version() -> tuple[int, int]:
    major, minor = numba.__version__.split(".")[:2]
    return int(major), int("".join(c for c in minor if c.isdigit()) or 0)


def _probe():  # a function of this file: what a cache locator is asked about
    pass


def _checks() -> list[tuple[str, Callable[[], object]]]:
    """(what, check): a check returns a true value when the internal is as expected."""
    def slots():
        model = default_manager.lookup(types.FunctionType(types.none()))
        return (tuple(model._fields) == FUNCTION_SLOTS
                and all(m == types.voidptr for m in model._members))

    def locators():
        return all(callable(getattr(c, "from_function", None))
                   and callable(getattr(c, "get_cache_path", None))
                   for c in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator))

    def function_cache():
        try:
            fc = caching.FunctionCache(_probe)
        except RuntimeError:  # no writable cache folder at all: nothing is cached, no change
            return all(callable(getattr(caching.FunctionCache, m, None))
                       for m in ("load_overload", "save_overload"))
        return (isinstance(fc._cache_path, str) and isinstance(fc._impl.filename_base, str)
                and callable(fc.load_overload) and callable(fc.save_overload))

    lo, hi = SUPPORTED
    return [
        (f"Numba {numba.__version__} is outside the tested range "
         f"{lo[0]}.{lo[1]}-{hi[0]}.{hi[1] - 1} (tested on {TESTED})",
         lambda: lo <= _version() < hi),
        (f"an import of Numba's internals failed ({_IMPORT_ERROR})",
         lambda: _IMPORT_ERROR is None),
        ("numba.experimental.function_type.FunctionModel no longer holds the void* slots "
         f"{', '.join(FUNCTION_SLOTS)}", slots),
        ("numba.core.cgutils.create_struct_proxy is gone",
         lambda: callable(getattr(cgutils, "create_struct_proxy", None))),
        ("a compile result no longer carries library and fndesc",
         lambda: {"library", "fndesc"} <= set(CR_FIELDS)),
        ("JITCodeLibrary.get_pointer_to_function is gone", lambda: callable(getattr(
            codegen.JITCodeLibrary, "get_pointer_to_function", None))),
        ("FunctionDescriptor.llvm_func_name is gone",
         lambda: isinstance(getattr(funcdesc.FunctionDescriptor, "llvm_func_name", None),
                            property)),
        ("the _nrt target option is gone", lambda: hasattr(cpu.CPUTargetOptions, "_nrt")),
        ("numba.core.caching's locators changed", locators),
        ("numba.core.caching.FunctionCache changed (_cache_path, _impl.filename_base, "
         "load_overload, save_overload)", function_cache),
    ]


@functools.cache
def problem() -> str | None:
    """``None`` when every internal the engine uses is as on :data:`TESTED`, else one line
    naming the first that is not (computed once per process)."""
    for what, check in _checks():
        try:
            if not check():
                return what
        except Exception as err:  # noqa: BLE001 - a missing attribute is the answer
            return f"{what} ({type(err).__name__}: {err})"
    return None


def problems() -> list[str]:
    """Every check of :func:`problem` that fails (for a test's message)."""
    out = []
    for what, check in _checks():
        try:
            ok = check()
        except Exception as err:  # noqa: BLE001
            ok, what = False, f"{what} ({type(err).__name__}: {err})"
        if not ok:
            out.append(what)
    return out


# ---- first-class law kernels -------------------------------------------------------------

def address_intrinsic(ftype, doc: str):
    """An intrinsic ``at(addr)`` that turns the integer ``addr`` into a first-class function of
    type ``ftype`` whose Numba-convention slot is ``addr`` (its C-wrapper and Python-object
    slots stay null: the loop calls the Numba-convention address directly, and never reads
    them)."""
    def at(typingctx, addr):
        if not isinstance(addr, types.Integer):
            return None

        def codegen(context, builder, signature, args):
            voidptr = context.get_value_type(types.voidptr)
            fn = cgutils.create_struct_proxy(ftype)(context, builder)
            fn.c_addr = ir.Constant(voidptr, None)
            fn.py_addr = ir.Constant(voidptr, None)
            fn.jit_addr = builder.inttoptr(args[0], voidptr)
            return fn._getvalue()

        return ftype(addr), codegen

    at.__doc__ = doc
    if intrinsic is None:  # pragma: no cover - another Numba: the public path never calls it
        return at
    return intrinsic(at)


def jit_address(cres) -> int:
    """Address of a compile result's function in Numba's own calling convention."""
    return cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)


# ---- the disk cache ----------------------------------------------------------------------

def cache_dir_of(py_file: Path) -> Path:
    """Where Numba keeps the compiled code of functions defined in ``py_file`` (its own
    locators, in its own order: ``$NUMBA_CACHE_DIR``, else the file's ``__pycache__``)."""
    for cls in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator):
        loc = cls.from_function(_probe, str(py_file))
        if loc is not None:
            return Path(loc.get_cache_path())
    return py_file.parent / "__pycache__"


def dispatcher_cache_path(dispatcher) -> Path | None:
    """The folder of a disk-cached dispatcher's entries, or None (not disk-cached)."""
    path = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    return Path(path) if path else None


def is_cache_load_failure(err: BaseException) -> bool:
    """Whether ``err`` came out of Numba's cache loading (a corrupt index or data file)."""
    for frame in traceback.extract_tb(err.__traceback__):
        f = frame.filename.replace(os.sep, "/")
        if f.endswith(("numba/core/caching.py", "numba/core/serialize.py")):
            return True
    return False


def is_numba_error(err: BaseException) -> bool:
    """Whether ``err`` is one of Numba's compile errors (typing, lowering, unsupported)."""
    return type(err).__module__.startswith("numba.core.errors")


_NOTICED: list[str] = []


def _notice_damage(name: str, where: str, why: str) -> None:
    """One notice per process, however many entries heal in it."""
    if not _NOTICED:
        _NOTICED.append(name)
        print(f"smcarm: notice: rebuilt damaged compile-cache entries of smcarm's cached "
              f"kernels in {where} (first: {name}, {why})", file=sys.stderr)


def _stamp(p: Path) -> list:
    st = p.stat()
    return [st.st_size, st.st_mtime_ns]


if caching is not None:
    class HealingCache(caching.FunctionCache):
        """Numba's cache of one function whose entries are verified and, damaged, rebuilt.

        When it saves an entry it records a SHA-256 of the function's index and data files
        (``<base>.sums.json`` beside them); before it loads, a file whose size and mtime are
        the recorded ones but whose content is not (bit rot) is deleted, and a load that
        fails (a truncated or garbled file: ``UnpicklingError``, ``EOFError``...) deletes
        the function's files. Either way Numba compiles the function again and saves it, and
        one notice line says so (:func:`_notice_damage`)."""

        def _files(self) -> list[Path]:
            base = self._impl.filename_base
            try:
                return sorted(p for p in Path(self._cache_path).iterdir()
                              if p.name.startswith(base + ".")
                              and p.suffix in (".nbi", ".nbc"))
            except OSError:
                return []

        def _sums_path(self) -> Path:
            return Path(self._cache_path) / f"{self._impl.filename_base}.sums.json"

        def _read_sums(self) -> dict:
            try:
                sums = json.loads(self._sums_path().read_text())
                return sums if isinstance(sums, dict) else {}
            except (OSError, ValueError):
                return {}

        def _record(self) -> None:
            sums = {}
            for p in self._files():
                try:
                    sums[p.name] = _stamp(p) + [hashlib.sha256(p.read_bytes()).hexdigest()]
                except OSError:
                    continue
            tmp = self._sums_path().with_name(f".{self._sums_path().name}.{os.getpid()}")
            try:
                tmp.write_text(json.dumps(sums, sort_keys=True))
                os.replace(tmp, self._sums_path())
            except OSError:
                pass  # unwritable: the entries still work, unverified

        def _drop(self) -> None:
            for p in self._files():
                try:
                    p.unlink()
                except OSError:
                    pass

        def _bit_rot(self) -> str | None:
            sums = self._read_sums()
            for p in self._files():
                rec = sums.get(p.name)
                if not (isinstance(rec, list) and len(rec) == 3):
                    continue
                try:
                    if (_stamp(p) == rec[:2]
                            and hashlib.sha256(p.read_bytes()).hexdigest() != rec[2]):
                        return p.name
                except OSError:
                    continue
            return None

        def load_overload(self, sig, target_context):
            name = self._impl.filename_base.split("-", 1)[0]
            bad = self._bit_rot()
            if bad is not None:
                self._drop()
                _notice_damage(name, self._cache_path, f"checksum of {bad}")
                return None
            try:
                return super().load_overload(sig, target_context)
            except Exception as err:  # noqa: BLE001 - any failure to load is a damaged entry
                if isinstance(err, OSError) and not is_cache_load_failure(err):
                    raise
                self._drop()
                _notice_damage(name, self._cache_path, type(err).__name__)
                return None

        def save_overload(self, sig, data):
            super().save_overload(sig, data)
            self._record()


def cached_jit(**options):
    """``njit(cache=True, **options)`` whose disk-cache entries heal (:class:`HealingCache`);
    plain ``njit(cache=True, …)`` where :func:`problem` says the internals differ."""
    base = njit(cache=True, **options)

    def decorate(fn):
        dispatcher = base(fn)
        if problem() is None:
            dispatcher._cache = HealingCache(dispatcher.py_func)
        return dispatcher

    return decorate
