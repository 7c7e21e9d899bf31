"""A law's kernels compiled for the loop, and their addresses.

For each law, :func:`law_module` writes a module that compiles the law's two kernels (for the
argument types the loop calls them with, without reference counting where they allow it), and
:func:`law_addresses` hands the loop their addresses, two integers
(:mod:`smcarm.engine.firstclass`); a new law costs its kernels' compile alone (under a second;
``benchmarks/bench_compile.py``), not a new closed loop's.
"""

from __future__ import annotations

import hashlib
import sys
import types

from smcarm.engine.codegen import _LAW_SOURCE
from smcarm.engine.integrity import (
    _GENERATED,
    _heal,
    _notice_unwritable,
    _record_all,
    import_generated,
)
from smcarm.engine.keys import importable, law_digest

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
