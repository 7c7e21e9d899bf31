"""One compiled closed loop per model kind and one compiled kernel module per law, generated
and kept on disk.

Why generated modules: Numba can compile a loop that takes kernels as arguments, but a cache
entry keyed by a dispatcher-typed argument never matches in a new process (the dispatcher is
rebuilt as a new object), so such a loop would be recompiled in every process. Instead:

* for each model kind, :func:`loop_module` writes the template's text with the block between
  its ``kernels`` markers replaced by imports of the model's kernels and by
  ``jit = njit(cache=True, …)``: the model's kernels are compile-time constants of the loop;
* for each law, :func:`law_module` writes a module that compiles the law's two kernels (for
  the argument types the loop calls them with, without reference counting where they allow
  it), and :func:`law_addresses` hands the loop their addresses, two integers
  (:mod:`smcarm.engine.firstclass`).

Every compiled signature then holds only arrays and numbers, and Numba's on-disk cache works;
a model kind's loop (5–13 s of CPU) is compiled once for all laws and robots of that kind, and
a new law costs its kernels' compile alone (under a second; ``benchmarks/bench_compile.py``).

Each file name hashes the kernels' qualified names and the source of every module whose compiled
code it contains: the template, the kernels' modules (a plugin law's included) and,
transitively, the modules of every compiled function they call (:func:`dependency_files`).
Editing a law, a model or the engine therefore never loads stale machine code, while editing
code the loop does not contain (plots, reports, the CLI) keeps every compiled loop.

The cache folder keeps an index (:data:`INDEX_FILE`) of the modules smcarm wrote there:
``smcarm cache`` lists and clears only those (:func:`cache_entries`, :func:`clear_cache`). Every
use of Numba's internals (addresses of compile results, ``_nrt``, the disk cache's classes) goes
through :mod:`smcarm._numba`; where its guard fails, :func:`public_loop` runs the
template on Numba's public API.

Two fallbacks run the same template text:

* kernels that are compiled but cannot be imported by name (defined in ``__main__`` or a
  closure): their module (the loop's, or the law's) is executed in memory with the kernels as
  globals and compiled without the disk cache;
* kernels that Numba cannot compile (a law in plain NumPy, a model over Python bindings): the
  module is executed with ``jit`` = identity and the kernels' Python functions, i.e. the loop
  runs as plain Python (slow; for prototyping; :func:`python_module`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import re
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from smcarm.engine import template

#: Names of the model kernels the template's kernels block binds, in the order
#: :func:`loop_module` takes them.
KERNELS = ("M_k", "bias_k")
#: The model kind's forward dynamics (:func:`smcarm.robots.base.forward_dynamics_kernel`),
#: found from its mass-matrix kernel; without one the template's ``fd_lu`` serves.
FD = "fd_k"
_BEGIN = "# ---- kernels:"
_END = "# ---- end of kernels"
_FIRST_CLASS = "from smcarm.engine.firstclass import inputs_at, torque_at, zdot_at\n"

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


def _code_names(code) -> set[str]:
    """Global names a code object (and the code nested in it) refers to."""
    names = set(code.co_names)
    for const in code.co_consts:
        if inspect.iscode(const):
            names |= _code_names(const)
    return names


def is_compiled(fn) -> bool:
    """Whether ``fn`` is a Numba dispatcher (usable inside a compiled loop)."""
    from numba.extending import is_jitted

    return is_jitted(fn)


def dependency_files(funcs) -> list[Path]:
    """Source files of ``funcs`` and of every compiled function they reach through their
    globals (the code a Numba compile of ``funcs`` contains), sorted. Plain functions of the
    same module are followed too (the template's, before ``jit`` makes them compiled), and so
    are modules named as globals (``biftsmc.torque``): the module's file and the compiled
    functions reached as its attributes."""
    files: set[Path] = set()
    seen: set[int] = set()
    stack = list(funcs)
    while stack:
        obj = stack.pop()
        py = getattr(obj, "py_func", obj)
        if not inspect.isfunction(py) or id(py) in seen:
            continue
        seen.add(id(py))
        try:
            files.add(Path(inspect.getsourcefile(py)).resolve())
        except TypeError:
            continue
        glb = py.__globals__
        names = _code_names(py.__code__)
        for k in names:
            f = glb.get(k)
            if inspect.ismodule(f):
                # ``module.fn`` (ABIFTSMC calls ``biftsmc.torque``): the module's source (its
                # constants compile in too) and every compiled function the code names in it
                # (numpy, math: only when the code reaches a compiled function in them)
                reached = [a for a in (getattr(f, m, None) for m in names) if is_compiled(a)]
                src = getattr(f, "__file__", None)
                ours = f.__name__.partition(".")[0] == py.__module__.partition(".")[0]
                if src and src.endswith(".py") and (reached or ours):
                    files.add(Path(src).resolve())
                stack.extend(reached)
            elif is_compiled(f) or (inspect.isfunction(f) and f.__module__ == py.__module__):
                stack.append(f)
    return sorted(files)


def _template_functions() -> list:
    return [f for f in vars(template).values() if inspect.isfunction(f)
            and f.__module__ == template.__name__]


def _source_digest(funcs, extra: tuple[Path, ...] = ()) -> str:
    """A hash of the source of every file :func:`dependency_files` finds for ``funcs``, and
    of ``extra``."""
    h = hashlib.sha1()
    for path in sorted({*dependency_files(funcs), *extra}):
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _code_digest(kernels) -> str:
    """The source digest of a loop module: the template, the intrinsics its header imports
    and the model ``kernels``."""
    from smcarm import _numba as numba_internals
    from smcarm.engine import firstclass

    return _source_digest([*_template_functions(), *kernels],
                          (Path(firstclass.__file__).resolve(),
                           Path(numba_internals.__file__).resolve()))


def law_digest(law) -> str:
    """The source digest of a law's kernel module: its kernels and what they call."""
    return _source_digest([law.torque, law.zdot])


def importable(fn) -> tuple[str, str] | None:
    """``(module, name)`` under which ``fn`` can be imported, or None."""
    py = getattr(fn, "py_func", fn)
    mod, qual = getattr(py, "__module__", None), getattr(py, "__qualname__", "")
    if not mod or mod == "__main__" or "<" in qual or "." in qual:
        return None
    m = sys.modules.get(mod)
    if m is None or getattr(m, qual, None) is not fn:
        return None
    return mod, qual


def generated_source(header: str) -> str:
    """The template's text with its kernels block replaced by ``header``."""
    src = Path(template.__file__).read_text(encoding="utf-8")
    begin = src.index(_BEGIN)
    end = src.index("\n", src.index(_END)) + 1
    return src[:begin] + header + src[end:]


def _exec(name: str, source: str, path: str, bound: dict) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__file__ = path
    module.__dict__.update(bound)
    exec(compile(source, path, "exec"), module.__dict__)
    module.__dict__.update(bound)  # the kernels, over the template's placeholders
    return module


def _with_fd(kernels: dict) -> dict:
    """``kernels`` with the model kind's forward-dynamics kernel under :data:`FD`, where it
    has one (compiled as the other kernels are, or all plain Python)."""
    from smcarm.robots.base import forward_dynamics_kernel

    fd = forward_dynamics_kernel(kernels["M_k"])
    if fd is not None and is_compiled(fd) == is_compiled(kernels["M_k"]):
        kernels[FD] = fd
    return kernels


def loop_module(M_k: Callable, bias_k: Callable) -> types.ModuleType:
    """The compiled template for a model kind's kernels (every law runs in it).

    Cached on disk when the kernels are importable by name, compiled in memory otherwise (see
    the module docstring). Use :func:`python_module` for kernels Numba cannot compile.
    """
    kernels = _with_fd(dict(zip(KERNELS, (M_k, bias_k), strict=True)))
    names = {k: importable(f) for k, f in kernels.items()}
    key = tuple((k, names[k] or id(f)) for k, f in kernels.items())
    hit = _LOADED.get(key)
    if hit is not None:
        return hit
    module = None
    if all(names.values()):
        module = _on_disk(key, names, kernels)
    if module is None:
        header = ("from numba import njit\n\n" + _FIRST_CLASS
                  + "\njit = njit(error_model='numpy')\n")
        module = _exec(f"smcarm_loop_mem_{abs(hash(key))}", generated_source(header),
                       template.__file__, kernels)
    _LOADED[key] = module
    return module


def _on_disk(key, names, kernels) -> types.ModuleType | None:
    digest = hashlib.sha1(repr((key, _code_digest(kernels.values()))).encode()).hexdigest()
    modname = f"smcarm_loop_{digest[:20]}"
    imports = "\n".join(f"from {m} import {q} as {k}" for k, (m, q) in names.items())
    header = (f'"""Generated by smcarm.engine.cache from smcarm.engine.template; safe to '
              f'delete."""\nfrom numba import njit\n\n{imports}\n{_FIRST_CLASS}\n'
              f"jit = njit(cache=True, error_model='numpy')\n")
    if modname in _IN_MEMORY:
        return None
    try:
        return import_generated(modname, generated_source(header))
    except OSError as err:  # read-only home, full disk: compile in memory instead
        _notice_unwritable(err)
        return None


_LAW_SOURCE = '''"""Generated by smcarm.engine.cache: the kernels of law {label}, compiled for the
closed loop; safe to delete."""
from numba import njit

from smcarm.engine.cache import relocated
from smcarm._numba import LEAN
{imports}
# without reference counting first: a kernel's arrays are the loop's, borrowed for the call,
# and counting them cost 100 ns per 2R stage (measured); a kernel that allocates needs it
lean = njit(cache={cache}, error_model="numpy", **LEAN)
counted = njit(cache={cache}, error_model="numpy")

torque = lean(relocated(law_torque, __file__, "torque"))
zdot = lean(relocated(law_zdot, __file__, "zdot"))
torque_counted = counted(relocated(law_torque, __file__, "torque_counted"))
zdot_counted = counted(relocated(law_zdot, __file__, "zdot_counted"))
'''


def relocated(kernel: Callable, path: str, name: str) -> Callable:
    """The Python function of ``kernel`` as if defined in file ``path`` under ``name`` (same
    code and globals), so that Numba keeps its compiled code with that file's cache entries:
    a generated module whose name changes whenever the code it compiles in does."""
    py = getattr(kernel, "py_func", kernel)
    fn = types.FunctionType(py.__code__.replace(co_filename=path, co_name=name),
                            py.__globals__, name, py.__defaults__, py.__closure__)
    fn.__qualname__ = name
    fn.__module__ = py.__module__
    return fn


#: Compiled law kernels by the ids of the law's (torque, zdot): their addresses for the loop,
#: and the compile results that keep that code alive for the process.
_LAW_CODE: dict[tuple, tuple] = {}


def law_module(law) -> types.ModuleType:
    """The module that compiles the law's two kernels for the loop (each without reference
    counting, and with it as ``*_counted``), written once into :func:`cache_dir` and cached
    on disk by Numba (in memory for kernels that cannot be imported by name). The file name
    hashes the kernels' names and the source of every module their compiled code contains
    (:func:`dependency_files`), as a loop module's does."""
    kern = {"law_torque": law.torque, "law_zdot": law.zdot}
    names = {k: importable(f) for k, f in kern.items()}
    if all(names.values()):
        imports = "".join(f"from {m} import {q} as {k}\n" for k, (m, q) in names.items())
        digest = hashlib.sha1(repr((tuple(names.items()), law_digest(law))).encode()
                              ).hexdigest()
        modname = f"smcarm_law_{digest[:20]}"
        hit = _GENERATED.get(modname) or sys.modules.get(modname)
        if hit is not None:
            return hit
        source = _LAW_SOURCE.format(label=law.label, imports=imports, cache=True)
        try:
            return import_generated(modname, source)
        except OSError as err:
            _notice_unwritable(err)
    module = types.ModuleType(f"smcarm_law_mem_{id(law.torque)}_{id(law.zdot)}")
    module.__file__ = f"<{module.__name__}>"
    module.__dict__.update(kern)
    exec(compile(_LAW_SOURCE.format(label=law.label, imports="", cache=False),
                 f"<{module.__name__}>", "exec"), module.__dict__)
    return module


def law_addresses(law) -> tuple[int, int]:
    """Addresses of the compiled torque and state-derivative kernels of ``law`` for the
    loop's :func:`~smcarm.engine.firstclass.torque_at` / ``zdot_at``; each kernel is compiled
    (or loaded from the disk cache) once per process for exactly the argument types the loop
    calls it with. Raises Numba's error when a kernel does not compile."""
    from smcarm import _numba as numba_internals
    from smcarm.engine.firstclass import TORQUE_ARGS, ZDOT_ARGS

    why = numba_internals.problem()
    if why is not None:
        raise RuntimeError(f"law kernel addresses need Numba's internals: {why}")
    key = (id(law.torque), id(law.zdot))
    hit = _LAW_CODE.get(key)
    if hit is not None:
        return hit[0]
    module = law_module(law)
    try:
        cres = [_compile_lean(module, f, args)
                for f, args in (("torque", TORQUE_ARGS), ("zdot", ZDOT_ARGS))]
    except Exception as err:
        if _heal(module, err):
            return law_addresses(law)
        raise
    _record_all()
    addr = tuple(_jit_address(c) for c in cres)
    _LAW_CODE[key] = (addr, cres, law.torque, law.zdot)  # the kernels too: their ids stay
    return addr


def _compile_lean(module: types.ModuleType, name: str, args: tuple):
    """Kernel ``name`` of a law module compiled for ``args`` without reference counting, or,
    for a kernel that needs it (one that allocates), with it."""
    try:
        return _compile(getattr(module, name), args)
    except Exception as err:  # noqa: BLE001 - a Numba failure: try the counted variant
        if isinstance(err, KernelContractError) or _numba_failure(err) is None:
            raise
        return _compile(getattr(module, name + "_counted"), args)


def _jit_address(cres) -> int:
    """Address of a compile result's function in Numba's own calling convention (what
    :mod:`smcarm.engine.firstclass` calls)."""
    from smcarm._numba import jit_address

    return jit_address(cres)


class KernelContractError(TypeError):
    """A law kernel that compiles but breaks the kernel contract (it returns a value)."""


def _compile(dispatcher, args):
    from numba import types as nt

    dispatcher.compile(args)
    cres = dispatcher.overloads[args]
    if cres.signature.return_type != nt.none:  # the loop's call assumes no return value
        name = dispatcher.py_func.__name__.removesuffix("_counted")
        raise KernelContractError(f"{name} returns {cres.signature.return_type}; a law kernel "
                                  "writes into out and returns nothing")
    return cres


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


def python_module(M_k: Callable, bias_k: Callable) -> types.ModuleType:
    """The template as plain Python, for kernels Numba cannot compile.

    Compiled model kernels are called through their Python functions, so that the whole loop
    runs in one interpreter (a compiled call per stage would not be faster than the
    interpreted arithmetic around it); the law's kernels enter as Python functions too
    (:func:`closed_loop`).
    """
    kernels = {k: getattr(f, "py_func", f) for k, f in _with_fd(
        dict(zip(KERNELS, (M_k, bias_k), strict=True))).items()}
    key = ("python",) + tuple(id(f) for f in kernels.values())
    hit = _LOADED.get(key)
    if hit is None:  # the template as it stands: its kernels block is the Python path's
        hit = _exec(f"smcarm_loop_py_{abs(hash(key))}",
                    Path(template.__file__).read_text(encoding="utf-8"), template.__file__,
                    kernels)
        _LOADED[key] = hit
    return hit


_FAILED: dict[tuple, str] = {}   # kernels Numba could not compile → why
_NOTICED: set[tuple] = set()


def _notice(law, why: str) -> None:
    key = (law.key, why)
    if key not in _NOTICED:
        _NOTICED.add(key)
        print(f"smcarm: notice: law {law.key!r} runs on the Python-path loop ({why}); expect "
              f"it to be 100-150x slower than a compiled law (docs/own-law.md)", file=sys.stderr)


class ClosedLoop:
    """An engine module with one law's kernels bound: ``cl.loop(*args)`` is
    ``cl.module.loop(*args, cl.law)`` (the template's functions that call the law take it
    last; the others are the module's own).

    Attributes
    ----------
    module : module
        The generated module of the model kind (compiled, or the Python-path fallback).
    law : tuple
        Its last argument: the addresses of the law's compiled kernels
        (:func:`law_addresses`) and of the module's ``law_inputs`` (0 for a law without
        inputs), or, on the Python path, those functions themselves.
    compiled : bool
        Whether the module is compiled.
    """

    __slots__ = ("module", "law", "compiled")

    def __init__(self, module: types.ModuleType, law: tuple, compiled: bool):
        self.module, self.law, self.compiled = module, law, compiled

    def __getattr__(self, name: str):
        fn, law = getattr(self.module, name), self.law
        if "law" not in inspect.signature(getattr(fn, "py_func", fn)).parameters:
            return fn  # a helper that calls no law kernel (law_inputs, controller_views)
        return lambda *args: fn(*args, law)


def _failure_key(M_k, bias_k, law) -> tuple:
    return tuple(id(k) for k in (M_k, bias_k, law.torque, law.zdot))


def closed_loop(M_k: Callable, bias_k: Callable, law) -> ClosedLoop:
    """The engine module (compiled, or the Python fallback) for a model's kernels, with the
    law's kernels bound (:class:`ClosedLoop`)."""
    from smcarm import _numba as numba_internals

    kernels = (M_k, bias_k, law.torque, law.zdot)
    key = _failure_key(M_k, bias_k, law)
    if key not in _FAILED and all(is_compiled(k) for k in kernels):
        why = numba_internals.problem()
        if why is not None:
            return public_loop(M_k, bias_k, law, why)
        try:
            module = loop_module(M_k, bias_k)
            return ClosedLoop(module, law_addresses(law) + (_inputs_address(module, law),),
                              True)
        except Exception as err:  # noqa: BLE001 - a Numba failure means "cannot compile"
            why = _numba_failure(err)
            if why is None:
                raise
            _FAILED[key] = (str(err) if isinstance(err, KernelContractError)
                            else f"Numba could not compile it: {why}")[:200]
    _notice(law, _FAILED.get(key, "its kernels are not Numba functions"))
    module = python_module(M_k, bias_k)
    return ClosedLoop(module, (getattr(law.torque, "py_func", law.torque),
                               getattr(law.zdot, "py_func", law.zdot), module.law_inputs), False)


_PUBLIC_HEADER = """from numba import njit

jit = njit(error_model="numpy")


@njit(inline="always")
def torque_at(f):  # the public path: the law's kernel is its own dispatcher, passed in
    return f


zdot_at = inputs_at = torque_at
"""
_NOTICED_PUBLIC: set[str] = set()


def public_loop(M_k: Callable, bias_k: Callable, law, why: str) -> ClosedLoop:
    """The closed loop on Numba's public API alone, for a Numba whose internals differ from
    those the engine was tested on (:func:`smcarm._numba.problem` says how):
    the template compiled in memory with the law's dispatchers passed in as its last argument
    (Numba types each as its own dispatcher, so the loop compiles for each law, in every
    process: 5-13 s of CPU, and nothing is kept on disk). The same operations in the same
    order as the address path: results equal bit for bit (tests/test_engine_firstclass.py)."""
    import warnings

    if why not in _NOTICED_PUBLIC:
        _NOTICED_PUBLIC.add(why)
        print(f"smcarm: notice: {why}; the closed loop runs on Numba's public dispatcher "
              "path instead (compiled per law in every process, not kept on disk)",
              file=sys.stderr)
        # Numba flags a dispatcher passed as a value as experimental, once per compile
        warnings.filterwarnings("ignore", message=r".*First-class function type feature")
    kernels = _with_fd(dict(zip(KERNELS, (M_k, bias_k), strict=True)))
    key = ("public",) + tuple(id(f) for f in kernels.values())
    module = _LOADED.get(key)
    if module is None:
        module = _exec(f"smcarm_loop_pub_{abs(hash(key))}", generated_source(_PUBLIC_HEADER),
                       template.__file__, kernels)
        _LOADED[key] = module
    return ClosedLoop(module, (law.torque, law.zdot, module.law_inputs), True)


_INPUTS: dict[str, tuple] = {}  # loop module name -> (address of law_inputs, its code)


def _inputs_address(module: types.ModuleType, law) -> int:
    """Address of the module's compiled ``law_inputs`` for a law that declares inputs (0, never
    called, for one that does not: the loop calls it only where an input offset is set)."""
    from smcarm.engine.firstclass import INPUTS_ARGS

    if not law.inputs:
        return 0
    hit = _INPUTS.get(module.__name__)
    if hit is None:
        cres = _compile(module.law_inputs, INPUTS_ARGS)
        hit = (_jit_address(cres), cres)
        _INPUTS[module.__name__] = hit
        _record_all()
    return hit[0]


def _numba_failure(err: BaseException) -> str | None:
    """One line for a Numba compile error (or a law kernel that returns a value), None for
    any other exception."""
    from smcarm._numba import is_numba_error

    if not (is_numba_error(err) or isinstance(err, KernelContractError)):
        return None
    first = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return f"{type(err).__name__}: {first}"


def _kernel_failure(M_k: Callable, bias_k: Callable) -> str | None:
    """Compile the model kernels alone for the argument types the template gives them
    (float64, C-contiguous): the Numba error of the first one that fails, or None when both
    compile (an error of the enclosing call then came from its arguments, not the model)."""
    from numba import types as nt

    v, m = nt.float64[::1], nt.float64[:, ::1]
    for kern, sig in ((M_k, (v, v, m)), (bias_k, (v, v, v, v))):
        try:
            kern.compile(sig)
        except Exception as err:  # noqa: BLE001 - any Numba failure means "cannot compile"
            why = _numba_failure(err)
            if why is None:
                raise
            return why
    return None


def call(name: str, M_k: Callable, bias_k: Callable, law, *args):
    """``closed_loop(M_k, bias_k, law).<name>(*args)``; a law or model that Numba fails to
    compile falls back to the Python path (with one notice line) instead of failing.

    A law's kernels are compiled alone first (:func:`law_addresses`). After a Numba error of
    the loop itself, the model's kernels are compiled alone for their canonical argument
    types (:func:`_kernel_failure`); when they compile, the error came from the arguments of
    this call (a wrong shape or dtype) and is raised, and the pair keeps its compiled loop.
    """
    cl = closed_loop(M_k, bias_k, law)
    if not cl.compiled or cl.module.__name__.startswith("smcarm_loop_pub_"):
        return getattr(cl.module, name)(*args, cl.law)
    try:
        return call_generated(lambda: loop_module(M_k, bias_k), name, *args, cl.law,
                              label=f"{_kind_label(M_k)} models, which every law shares")
    except Exception as err:
        from smcarm._numba import is_numba_error

        if not is_numba_error(err):
            raise  # not a compile failure
        why = _kernel_failure(M_k, bias_k)
        if why is None:
            raise  # the kernels compile: these arguments are wrong, the model is fine
        _FAILED[_failure_key(M_k, bias_k, law)] = f"Numba could not compile it: {why}"[:200]
        return call(name, M_k, bias_k, law, *args)


def _kind_label(M_k) -> str:
    py = getattr(M_k, "py_func", M_k)
    return getattr(py, "__module__", "?").rpartition(".")[2]


def call_generated(resolve: Callable[[], types.ModuleType], name: str, *args,
                   label: str | None = None):
    """``resolve().<name>(*args)`` for a generated module, healing its disk cache: after a
    failure that :func:`_heal` can repair, the module is resolved again and the call retried
    once; after a success, the checksums of new cache files are recorded.

    When the call has to compile (nothing of ``name`` in this process nor in the disk cache),
    one line on stderr says so first (on a terminal, or with ``SMCARM_COMPILE_NOTICE=1``): a
    one-time cost, and how long the last compile on this machine took
    (:func:`compile_estimate`); ``label`` names what is compiled."""
    module = resolve()
    fn = getattr(module, name)
    compiling = _will_compile(module, fn)
    if compiling:
        _notice_compile(module, label)
    loaded = len(getattr(fn, "overloads", ()))
    c0 = time.process_time()
    try:
        out = fn(*args)
    except Exception as err:
        if _heal(module, err):
            return call_generated(resolve, name, *args, label=label)
        raise
    if compiling:
        _remember_compile(time.process_time() - c0)
    if compiling or len(getattr(fn, "overloads", ())) != loaded:
        _record_all()  # new machine code (compiled or loaded): a folder listing, not per call
    return out


#: CPU seconds a first compile of a closed loop takes here before one was measured (a 2-core
#: machine: benchmarks/bench_compile.py).
COMPILE_SECONDS = 8.0
_COMPILE_FILE = "compile-seconds.json"
_NOTICED_COMPILE: set[str] = set()


def _will_compile(module: types.ModuleType, fn) -> bool:
    """Whether calling ``fn`` of ``module`` compiles: no machine code of it in this process and,
    for a disk-cached module, no index of it in Numba's cache."""
    if not is_compiled(fn) or fn.overloads:
        return False
    if module.__name__ not in _GENERATED:
        return True                       # compiled in memory: every new process compiles
    path = numba_cache_path(module)
    if path is None:
        return True
    stem = f"{module.__name__}.{fn.py_func.__name__}-"
    return not any(p.name.startswith(stem) and p.suffix == ".nbi"
                   for p in _entries(path, module.__name__))


def compile_estimate() -> float:
    """CPU seconds of the last first compile of a closed loop measured on this machine (kept
    in :func:`cache_dir`), else :data:`COMPILE_SECONDS`."""
    import json

    try:
        v = float(json.loads((cache_dir() / _COMPILE_FILE).read_text())["seconds"])
        return v if 0.0 < v < 1e4 else COMPILE_SECONDS
    except (OSError, ValueError, KeyError, TypeError):
        return COMPILE_SECONDS


def _remember_compile(seconds: float) -> None:
    import json

    try:
        _write_atomic(cache_dir() / _COMPILE_FILE, json.dumps({"seconds": round(seconds, 2)})
                      .encode())
    except OSError:
        pass  # an unwritable cache keeps the default estimate


def _compile_notices() -> bool:
    """Whether to announce compiles: on a terminal (``SMCARM_COMPILE_NOTICE`` = 1 / 0 forces it
    on / off), so that logs and pipes that parse stderr see only warnings and errors."""
    env = os.environ.get("SMCARM_COMPILE_NOTICE")
    if env in ("0", "1"):
        return env == "1"
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def _notice_compile(module: types.ModuleType, label: str | None) -> None:
    if module.__name__ in _NOTICED_COMPILE or not _compile_notices():
        return
    _NOTICED_COMPILE.add(module.__name__)
    what = f" ({label})" if label else ""
    kept = (f"kept in {cache_dir()} for later runs" if module.__name__ in _GENERATED
            else "not kept: the cache cannot be written")
    print(f"smcarm: compiling a closed loop{what}: a one-time cost of about "
          f"{compile_estimate():.0f} s of CPU, {kept}", file=sys.stderr, flush=True)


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
