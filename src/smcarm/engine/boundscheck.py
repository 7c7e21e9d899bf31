"""The first run of every law checks its kernels against its declaration.

A law's kernels are compiled Numba code: an index past the end of its work buffer reads another
array's memory (a wrong torque, no message) and an output the kernel forgets keeps whatever the
buffer held. :func:`ensure_checked` runs before the first closed loop of a law, built in or
plugin (entry point or :func:`~smcarm.laws.register_law`) alike, and refuses a law that

* reads or writes outside one of its arrays (the work buffer ``w`` past its declared blocks,
  a state, a gain row), or uses a negative index;
* leaves an entry of the torque or of the states' derivative unwritten (or not finite);
* reads a kernel argument it does not declare in ``reads`` (``M̂``, ``ĥ``, ``q̈``: it is given
  NaN there, so a read shows as a non-finite output).

How: the kernels' pure-Python functions (``.py_func``) run, with every Numba function they call
swapped for its own pure-Python function, on arrays of exactly the declared sizes that raise on
an out-of-range or negative index and name the array and the block; a kernel that cannot run as
plain Python (a Python exception where Numba would give ``inf``) is run compiled instead, on
arrays fenced by sentinel guards that must stay untouched. Gains: the defaults, else the middle
of the tuning range (:func:`smcarm.laws.check.sample_gains`); :data:`SAMPLES` random finite
states for each of :data:`SIZES` joints. It takes milliseconds and is done once per law
*digest* (its kernels' source, :func:`smcarm.engine.cache.law_digest`, and its declaration): a
marker file in the compile cache folder records a pass, so later processes skip it.
``smcarm laws --check`` is the slower, deeper check (compiled with Numba's bounds
checking, every shipped robot size, allocation counts).
"""

from __future__ import annotations

import hashlib
import types
from pathlib import Path

import numpy as np

from smcarm.errors import ScenarioError

#: Joint counts the first run checks (two sizes: a block offset ``k n`` differs between them).
SIZES = (2, 3)
#: Random states per size.
SAMPLES = 3
#: Bumped when the check itself changes, so that old markers do not vouch for a newer check.
VERSION = 1
#: Floats of guard either side of each array in the compiled fallback.
GUARD = 8
#: The guards' bit pattern: a quiet NaN (copies keep its bits) with a payload no arithmetic
#: produces.
_SENTINEL_BITS = np.uint64(0x7FF8_0000_DEAD_BEEF)

#: Modules whose attributes are never Numba functions (not proxied: speed).
_PLAIN_MODULES = ("numpy", "math", "numba", "cmath")
#: Laws checked in this process (id → law, kept alive so that the id is not reused).
_DONE: dict[int, object] = {}


class _OutOfRange(Exception):
    """An index outside an array of the kernels' arguments (carries the one-line reason)."""


class _Checked(np.ndarray):
    """An array that raises :class:`_OutOfRange` naming itself on an index outside it or a
    negative one (NumPy would wrap it, silently), in reads and writes, views included."""

    def __array_finalize__(self, obj):
        self._what = getattr(obj, "_what", None)
        self._root = getattr(obj, "_root", None)

    def _offset(self) -> int:
        """Where this view starts in the root array, in floats."""
        return (self.__array_interface__["data"][0] - self._root) // self.itemsize

    def _refuse(self, key, action: str, negative: bool = False):
        name, describe = self._what
        keys = key if isinstance(key, tuple) else (key,)
        where = None
        if self.ndim == 1 and isinstance(key, int | np.integer):
            where = int(key) if negative else self._offset() + int(key)
        idx = ", ".join(str(k) for k in keys) if where is None else str(where)
        if negative:
            raise _OutOfRange(f"{action} {name}[{idx}]: a negative index (NumPy and Numba "
                              "wrap it to the array's end, onto another entry)")
        raise _OutOfRange(f"{action} {name}[{idx}]: {describe(where, self.shape)}")

    def _check(self, key, action: str):
        keys = key if isinstance(key, tuple) else (key,)
        for k in keys:
            if isinstance(k, int | np.integer) and k < 0:
                self._refuse(key, action, negative=True)

    def __getitem__(self, key):
        self._check(key, "reads")
        try:
            return super().__getitem__(key)
        except IndexError:
            self._refuse(key, "reads")

    def __setitem__(self, key, value):
        self._check(key, "writes")
        try:
            super().__setitem__(key, value)
        except IndexError:
            self._refuse(key, "writes")


def _work_blocks(law, n: int) -> list[tuple[str, int, int]]:
    """``(name, start, size)`` of each block of ``w``: the law's work blocks, its inputs', and
    whatever the law class appends after them (an observer's solve scratch)."""
    from smcarm.laws.base import input_size

    out, at = [], 0
    for b in law.work:
        out.append((f"work block {b!r}", at, n))
        at += n
    for x in law.inputs:
        out.append((f"input {x!r}", at, input_size(x, n)))
        at += input_size(x, n)
    if law.work_size(n) > at:
        out.append(("the law's trailing scratch", at, law.work_size(n) - at))
    return out


def _describers(law, n: int) -> dict[str, tuple[str, object]]:
    """Each argument's name in messages, and ``describe(m, shape)``: where its absolute index
    ``m`` falls (``None``: a view's or a 2-D index, out of ``shape``)."""
    blocks = _work_blocks(law, n)
    size, nz = law.work_size(n), law.states_per_joint * n
    declared = f"work={law.work!r}" + (f", inputs={law.inputs!r}" if law.inputs else "")

    def work(m, shape=None):
        if m is None or m >= size:
            return (f"past the end of the work buffer ({size} floats for n = {n}: "
                    f"{declared}); declare every block the kernels use in ControlLaw(work=...)")
        return f"in {next(b for b, a, s in blocks if a <= m < a + s)}"

    def states(m, shape=None):
        if m is None or m >= nz:
            return (f"outside the {nz} states for n = {n} (states={law.states!r}, blocks of "
                    "n): declare every state the kernels use")
        return f"state {law.states[m // n]!r}, joint {m % n}"

    def plain(m, shape=None):
        if m is not None and m < n and shape is not None and len(shape) == 1 and shape[0] == n:
            return f"joint {m}"
        return f"outside its shape {shape} (n = {n})"

    def gains(m, shape=None):
        return f"outside its shape {shape}: rows {law.rows!r}, one column per joint (n = {n})"

    return {"w": ("w", work), "z": ("z", states), "dz": ("dz", states), "tau": ("tau", plain),
            "g": ("g", gains), "e": ("e", plain), "de": ("de", plain),
            "qdd_ref": ("qdd_ref", plain), "qdd": ("qdd", plain), "Mh": ("Mh", plain),
            "hh": ("hh", plain)}


def _checked(a: np.ndarray, what) -> _Checked:
    c = np.array(a, dtype=float, copy=True).view(_Checked)
    c._what = what
    c._root = c.__array_interface__["data"][0]
    return c


class _ModuleProxy:
    """A module whose Numba functions are read as their pure-Python versions."""

    def __init__(self, module, convert):
        self._m, self._convert = module, convert

    def __getattr__(self, name):
        return self._convert(getattr(self._m, name))


def pure_python(fn, _memo: dict | None = None):
    """``fn`` (a Numba dispatcher or a function) as plain Python all the way down: its
    ``py_func`` with every Numba function it reaches through its globals (directly or as
    ``module.name``) replaced the same way. Other values are left as they are."""
    memo = {} if _memo is None else _memo
    py = getattr(fn, "py_func", None)
    if py is None:
        return fn
    if id(fn) in memo:
        return memo[id(fn)]
    g = dict(py.__globals__)
    new = types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, py.__closure__)
    memo[id(fn)] = new

    def convert(v):
        if hasattr(v, "py_func"):
            return pure_python(v, memo)
        return v

    for k, v in list(g.items()):
        if hasattr(v, "py_func"):
            g[k] = pure_python(v, memo)
        elif isinstance(v, types.ModuleType) and v.__name__ not in _PLAIN_MODULES:
            g[k] = _ModuleProxy(v, convert)  # ``biftsmc.torque``: read through the proxy
    return new


def _guarded(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a`` copied into the middle of a buffer whose ends hold :data:`GUARD` sentinels; the
    view of exactly ``a``'s shape, and the buffer."""
    flat = np.ascontiguousarray(a, dtype=float).reshape(-1)
    buf = np.full(flat.size + 2 * GUARD, _SENTINEL_BITS, dtype=np.uint64).view(np.float64)
    buf[GUARD:GUARD + flat.size] = flat
    return buf[GUARD:GUARD + flat.size].reshape(np.shape(a)), buf


def _guards_intact(buf: np.ndarray) -> bool:
    bits = buf.view(np.uint64)
    return bool((bits[:GUARD] == _SENTINEL_BITS).all() and (bits[-GUARD:] == _SENTINEL_BITS).all())


def _run(kernel, name: str, args: dict, out_key: str, law, n: int,
         describe) -> tuple[str | None, np.ndarray]:
    """One call of ``kernel`` (``name``: ``"torque"`` or ``"zdot"``) on copies of ``args``;
    the problem found (or None) and the work buffer as the call left it."""
    order = (["t", "e", "de", "qdd_ref", "z", "Mh", "hh", "g", "w", out_key] if name == "torque"
             else ["t", "e", "de", "qdd_ref", "qdd", "z", "g", "w", out_key])
    call = {k: (_checked(v, describe[k]) if isinstance(v, np.ndarray) else v)
            for k, v in args.items()}
    try:
        with np.errstate(all="ignore"):  # NumPy scalars give inf/NaN as Numba does: no warning
            pure_python(kernel)(*(call[k] for k in order))
    except _OutOfRange as err:
        return f"{name} {err}", args["w"]
    except Exception:  # noqa: BLE001 - Python semantics where Numba's differ (1/0, sqrt(-1))
        bufs, call = {}, {}
        for k, v in args.items():
            if isinstance(v, np.ndarray):
                call[k], bufs[k] = _guarded(v)
            else:
                call[k] = v
        try:
            kernel(*(call[k] for k in order))
        except Exception as err:  # noqa: BLE001 - reported as the law's problem
            first = (str(err).strip().splitlines() or [""])[0]
            return f"{name} raised {type(err).__name__}: {first}"[:300], args["w"]
        bad = [k for k, b in bufs.items() if not _guards_intact(b)]
        if bad:
            return (f"{name} writes outside {bad[0]} (n = {n}; run compiled: the guard past "
                    "its ends was overwritten)"), args["w"]
    out = np.asarray(call[out_key])
    missing = np.flatnonzero(~np.isfinite(out))
    if missing.size:
        m = int(missing[0])
        label, desc = describe[out_key]
        return (f"{name} leaves {label}[{m}] ({desc(m, out.shape)}) unwritten or not finite "
                "(it was NaN-filled; reading an argument the law does not declare, given NaN, "
                f"shows so too: reads={law.reads!r})"), args["w"]
    return None, np.array(call["w"], dtype=float)


def find_problem(law, seed: int = 0) -> str | None:
    """The first problem :func:`ensure_checked` would refuse ``law`` for, or None."""
    from smcarm.laws.check import random_arguments, sample_gains

    rng = np.random.default_rng(seed)
    nan_M, nan_h = "M" not in law.reads, "h" not in law.reads
    for n in SIZES:
        g = sample_gains(law, n)
        describe = _describers(law, n)
        nz = law.states_per_joint * n
        for k in range(SAMPLES):
            e, de, ddr, qdd, z, Mh, hh, w = random_arguments(law, n, rng)
            if nan_M:
                Mh[:] = np.nan
            if nan_h:
                hh[:] = np.nan
            args = {"t": 0.01 * k, "e": e, "de": de, "qdd_ref": ddr, "z": z, "Mh": Mh,
                    "hh": hh, "g": g, "w": w, "tau": np.full(n, np.nan)}
            problem, w = _run(law.torque, "torque", args, "tau", law, n, describe)
            if problem is None and nz:
                # zdot after torque on the w torque left (a memo of the same stage is
                # allowed), with NaN for q̈ where the law says it does not read it
                args = {"t": args["t"], "e": e, "de": de, "qdd_ref": ddr, "z": z, "g": g,
                        "w": w, "qdd": qdd if law.reads_qdd else np.full(n, np.nan),
                        "dz": np.full(nz, np.nan)}
                problem = _run(law.zdot, "zdot", args, "dz", law, n, describe)[0]
            if problem is not None:
                return problem
    return None


def check_digest(law) -> str:
    """What a pass is recorded under: the kernels' source digest and the declaration."""
    from smcarm.engine.cache import law_digest

    try:
        code = law_digest(law)
    except Exception:  # noqa: BLE001 - kernels without a source file: their bytecode
        code = repr([getattr(getattr(f, "py_func", f), "__code__", None) and
                     getattr(f, "py_func", f).__code__.co_code for f in (law.torque, law.zdot)])
    decl = (code, law.key, type(law).__name__, law.work, law.inputs, law.states, law.rows,
            law.reads, repr(law.params), SIZES, SAMPLES, VERSION)
    return hashlib.sha1(repr(decl).encode()).hexdigest()[:20]


def _marker(law) -> Path:
    from smcarm.engine.cache import cache_dir

    return cache_dir() / "law-checks" / f"{check_digest(law)}.ok"


def ensure_checked(law, source: str | None = None) -> None:
    """Check ``law`` (module docstring) unless it passed before, in this process or (by its
    marker file) in an earlier one. ``source``: the scenario file, for the message.

    Raises
    ------
    ScenarioError
        One line naming the law and the block, field ``laws.<key>``.
    """
    if _DONE.get(id(law)) is law:
        return
    marker = _marker(law)
    if not marker.exists():
        problem = find_problem(law)
        if problem is not None:
            raise ScenarioError(f"law {law.key!r} ({law.origin}) failed its first-run check: "
                                f"{problem}", source, f"laws.{law.key}")
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{law.key} passed\n")
        except OSError:
            pass  # an unwritable cache: the check is repeated by the next process
    _DONE[id(law)] = law
