"""What every control law provides, and the shared pieces of its kernels.

A law is a pair of Numba kernels (no state outside their arguments) plus a declaration of its
gains, its internal states and its scratch space:

``torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out)``
    writes the joint torque into ``out`` from the tracking errors ``e = q − q_ref``,
    ``de = q̇ − q̇_ref``, the reference acceleration, the law's internal states ``z``, the nominal
    ``M̂(q)`` and bias ``ĥ = Ĉ(q,q̇)q̇ + Ĝ(q)``, and the gains ``g`` (shape ``(n_rows, n)``,
    one row per declared gain then one per derived constant, one column per joint).
``zdot(t, e, de, qdd_ref, qdd, z, g, w, out)``
    writes the derivative of the internal states given the joint acceleration ``qdd`` (the
    plant's, or an estimate). Laws without states write nothing (:func:`no_states`).

Reading gains and states by name
    A law module never writes a raw row number. It unpacks index constants from its declaration,
    ``KP, KD = gain_rows(PARAMS)`` (derived constants after the declared gains:
    ``gain_rows(PARAMS, DERIVED)``) and ``S, I = blocks(STATES)``, and reads ``g[KP, i]``
    and ``z[S * n + i]``. Module-level integers are compile-time constants for Numba, so a named
    read costs what ``g[0, i]`` costs.
State layout
    ``z`` holds the declared states in blocks of ``n``: state ``k`` of joint ``i`` is
    ``z[k * n + i]`` (the engine's anti-windup relies on it: ``m mod n`` is the joint of ``z[m]``).
Work buffer ``w``
    The law names its scratch blocks once, ``WORK = ("v", "memo")``, passes that tuple to
    :class:`ControlLaw` (``work=WORK``) and unpacks its indices from the same tuple,
    ``W_V, W_MEMO = blocks(WORK)``: block ``k`` of joint ``i`` is ``w[k * n + i]``. The engine
    sizes ``w`` from the declaration (``len(work) × n`` floats, then the inputs' blocks), so
    nothing is kept in step by hand. ``w`` is owned by one closed loop (one law, fixed gains)
    and NaN-filled when the loop starts. A law may keep values in it from ``torque`` to the
    ``zdot`` call of the same stage, keyed by the inputs they depend on so that a mismatch
    recomputes (BIFTSMC does: a quarter of its run). The first run of a law checks its
    kernels against the declaration (:mod:`smcarm.engine.boundscheck`).
Signals
    What a law reads is declared too: the measured ``q``, ``q̇`` (every law: its errors),
    the arguments named in ``reads`` (``"qdd"``: ``zdot`` reads the joint acceleration;
    ``"M"``, ``"h"``: ``torque`` reads ``M̂`` and ``ĥ``) and the ``inputs`` below.
    :attr:`ControlLaw.signals` lists them; the :class:`~smcarm.Controller` asks for ``qdd`` only
    when the law reads it, and the first-run check refuses a law that reads an argument it
    does not declare (it is given NaN there).
More inputs
    A law that needs more than the errors, ``M̂`` and ``ĥ`` declares them in ``inputs``: any of
    ``"q"``, ``"dq"`` (the measured joint state), ``"gravity"`` (the nominal ``Ĝ(q)``) and
    ``"coriolis"`` (the nominal ``Ĉ(q, q̇)`` as an n × n matrix, the Christoffel form, so that
    ``Ṁ − 2C`` is skew-symmetric). The engine writes them, before every ``torque`` call, into
    blocks of ``w`` after the law's own ``work`` blocks: ``WQ, WG = input_blocks(WORK,
    INPUTS)`` and ``w[WG * n + i]`` is ``Ĝ_i(q)``. PD with gravity compensation
    (:mod:`smcarm.laws.pdg`) is written so. ``"coriolis"`` takes ``n`` blocks and must come last
    in ``inputs`` (so that every block index stays a constant); it is stored by columns:
    ``Ĉ_ij = w[WC * n + j * n + i]``. The Slotine–Li law (:mod:`smcarm.laws.slotine_li`) reads
    it.
    ``"task"`` is the end effector in task space (``m ≤ 3`` world axes, the model's
    ``task_labels``), :func:`task_size` ``(n)`` floats from the block's start ``T``, at the
    offsets the ``T_*`` constants name: ``w[T + T_M]`` holds ``m``; ``T_X``, ``T_JDQ``: the
    position ``x(q)`` and ``J̇(q, q̇) q̇`` at the measured state; ``T_XD``, ``T_VD``, ``T_AD``:
    the task reference ``x_d``, ``ẋ_d``, ``ẍ_d``; ``T_J``: the Jacobian ``J(q)`` (``m × n``, by
    rows: ``J_rj = w[T + T_J + r n + j]``; the engine's scratch follows). The reference is
    the joint reference's image, ``x_d = x(q_ref)``, ``ẋ_d = J(q_ref) q̇_ref``,
    ``ẍ_d = J(q_ref) q̈_ref + J̇ q̇_ref``: the path whose inverse kinematics the scenario made.
    Like ``"coriolis"`` it must come last, and a law takes at most one of the two. The
    task-space computed torque (:mod:`smcarm.laws.tsctc`) reads it.

No robot class, no file, no global: the same law runs in a simulation, a batch and a real loop.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from smcarm._jit import inline_kernel, kernel
from smcarm.errors import ScenarioError, show, suggest


@dataclass(frozen=True)
class Param:
    """One gain of a control law.

    Parameters
    ----------
    name : str
        Key in scenario files and in ``gains`` dicts.
    doc : str
        Meaning and the paper's symbol.
    lo, hi : float
        Allowed open interval ``(lo, hi)``; ``lo_closed`` makes it ``[lo, hi)``.
    default : float, optional
        Value used when the scenario omits it; ``None`` means required.
    tune : (float, float), optional
        Search range for tuning; ``None`` for derived or safeguard parameters, which are not
        tuned unless asked for.
    log : bool
        Search ``tune`` on a log scale (positive gains spanning decades).
    unit : str
        SI unit (``"1/s"``; ``"1"`` for a pure number), shown by ``smcarm laws``.
    """

    name: str
    doc: str
    lo: float = 0.0
    hi: float = math.inf
    lo_closed: bool = False
    default: float | None = None
    tune: tuple[float, float] | None = None
    log: bool = True
    unit: str = ""

    def __post_init__(self):
        # a unit written the old way, in brackets at the end of ``doc``, is the unit
        if not self.unit:
            m = re.search(r"\s*\[([^\]]+)\]\s*$", self.doc)
            if m:
                object.__setattr__(self, "unit", m.group(1).strip())

    def describe_range(self) -> str:
        left = "[" if self.lo_closed else "("
        return f"{left}{self.lo:g}, {self.hi:g})"

    def ok(self, v: float) -> bool:
        above = v >= self.lo if self.lo_closed else v > self.lo
        return bool(np.isfinite(v) and above and v < self.hi)


@dataclass(frozen=True)
class ControlLaw:
    """A control law: its kernels and what it declares.

    Attributes
    ----------
    key : str
        Registry name (``"biftsmc"``).
    label : str
        Display name (``"BIFTSMC"``).
    params : tuple of Param
        Its gains, in the row order of the packed gain array.
    states : tuple of str
        Names of its internal states per joint (``z`` holds them in blocks of ``n``).
    torque, zdot : callable
        The Numba kernels (see module docstring).
    equations : str
        Where the law is in its paper.
    derive : callable, optional
        ``derive(g) -> g_full`` appends the rows named by ``derived``: constants computed once
        from the gains (e.g. BIFTSMC's ``φ``) so the kernels need not recompute them.
    derived : tuple of str
        Names of the rows ``derive`` appends.
    work : tuple of str
        Names of the law's scratch blocks in ``w`` (``n`` floats each; module docstring).
        The law module unpacks its block indices from the same tuple (:func:`blocks`).
    reads : tuple of str
        Which of the kernels' model and acceleration arguments the law reads, among
        :data:`READS`: ``"qdd"`` (``zdot``'s joint acceleration), ``"M"`` and ``"h"``
        (``torque``'s ``M̂``, ``ĥ``). Default: all three (a law that says nothing is assumed to
        read everything it is given). :attr:`signals` lists them with the inputs.
    validate : callable, optional
        ``validate(law, g, period, nominal, q0, source)``: the law's own checks of a run before
        it starts (packed gains ``g``, control period ``period``, 0 when continuous, the
        nominal model and the initial configuration); raises :class:`ScenarioError` or warns
        (:class:`LawWarning`). TDC checks its delay and its ``M̄`` so.
    inputs : tuple of str
        Extra inputs the engine writes into ``w`` before each ``torque`` call (module
        docstring): any of :data:`INPUTS`.
    origin : str
        Where the law comes from (``"smcarm"``, a plugin's distribution name, or the module of a
        law registered at run time); set by the registry.
    switching : bool
        True when the torque jumps between values at the sampling rate (a discontinuous
        ``sgn`` term acts on it directly, as in SMC); figures draw such torques thin and
        translucent underneath the smooth ones.
    """

    key: str
    label: str
    params: tuple[Param, ...]
    states: tuple[str, ...]
    torque: Callable
    zdot: Callable
    equations: str = ""
    derive: Callable | None = None
    switching: bool = False
    derived: tuple[str, ...] = ()
    work: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    origin: str = "smcarm"
    reads: tuple[str, ...] = ("qdd", "M", "h")
    validate: Callable | None = None

    def __post_init__(self):
        if (self.derive is None) != (not self.derived):
            raise ValueError(f"law {self.key!r}: 'derive' and 'derived' go together")
        if not all(isinstance(x, str) for x in self.work) or len(set(self.work)) != len(
                self.work):
            raise ValueError(f"law {self.key!r}: work must be a tuple of distinct block names, "
                             f"got {self.work!r}")
        if any(x not in READS for x in self.reads) or len(set(self.reads)) != len(self.reads):
            raise ValueError(f"law {self.key!r}: reads must be distinct names among {READS}, "
                             f"got {self.reads}")
        bad = [x for x in self.inputs if x not in INPUTS]
        if bad or len(set(self.inputs)) != len(self.inputs):
            raise ValueError(f"law {self.key!r}: inputs must be distinct names among {INPUTS}, "
                             f"got {self.inputs}")
        for big in VARIABLE_INPUTS:
            if big in self.inputs[:-1]:
                raise ValueError(f"law {self.key!r}: {big!r} (not one block of n) must be the "
                                 f"last of its inputs, got {self.inputs}")

    @property
    def states_per_joint(self) -> int:
        """Number of internal states per joint."""
        return len(self.states)

    @property
    def work_per_joint(self) -> int:
        """Scratch blocks of ``n`` floats the law declares (``len(work)``; read-only)."""
        return len(self.work)

    @property
    def reads_qdd(self) -> bool:
        """Whether ``zdot`` reads the joint acceleration (a law without states never does)."""
        return "qdd" in self.reads and bool(self.states)

    @property
    def signals(self) -> tuple[str, ...]:
        """What the law reads, in the fixed order of :data:`SIGNALS`: ``q`` and ``dq`` always
        (its errors), ``qdd`` when :attr:`reads_qdd`, ``M``, ``h`` from :attr:`reads`, and
        ``G``, ``C``, ``task`` from :attr:`inputs`."""
        have = {"q", "dq"} | {x for x in self.reads if x != "qdd"}
        if self.reads_qdd:
            have.add("qdd")
        have |= {_INPUT_SIGNAL[x] for x in self.inputs}
        return tuple(x for x in SIGNALS if x in have)

    def describe_signals(self) -> str:
        """:attr:`signals` in plain symbols, ``"q, q̇, q̈, M̂, ĥ"``."""
        return ", ".join(SIGNAL_LABELS[x] for x in self.signals)

    @property
    def rows(self) -> tuple[str, ...]:
        """Names of the rows of the packed gain array: declared gains, then derived ones."""
        return tuple(p.name for p in self.params) + self.derived

    def row(self, name: str) -> int:
        """Row of the gain (or derived constant) ``name`` in the packed gain array."""
        return self.rows.index(name)

    def work_size(self, n: int) -> int:
        """Length of the scratch buffer ``w`` for ``n`` joints (its inputs' blocks included)."""
        return self.work_per_joint * n + sum(input_size(x, n) for x in self.inputs)

    def input_offsets(self, n: int) -> np.ndarray:
        """Where the engine writes each of :data:`INPUTS` in ``w`` (``-1``: not an input)."""
        return np.array([(self.work_per_joint + self.inputs.index(x)) * n
                         if x in self.inputs else -1 for x in INPUTS], dtype=np.int64)

    def pack(self, gains: Mapping[str, object], n: int, source: str | None = None,
             prefix: str | None = None) -> np.ndarray:
        """Validate ``gains`` and pack them into an array of shape ``(len(params), n)``.

        Each gain is a number (used for every joint) or a list of ``n`` numbers.

        Raises
        ------
        ScenarioError
            Unknown name, missing required gain, wrong type or length, out-of-range value.
        """
        prefix = prefix or f"laws.{self.key}"
        known = {p.name for p in self.params}
        for k in gains:
            if k not in known:
                raise ScenarioError(f"unknown gain for {self.label}; expected one of "
                                    f"{sorted(known)}{suggest(k, known)}", source,
                                    f"{prefix}.{k}")
        out = np.empty((len(self.params), n))
        for row, p in enumerate(self.params):
            field = f"{prefix}.{p.name}"
            v = gains.get(p.name, p.default)
            if v is None:
                raise ScenarioError(f"missing required gain ({p.doc})", source, field)
            vals = _as_joint_vector(v, n, source, field)
            for x in vals:
                if not p.ok(x):
                    raise ScenarioError(f"expected a value in {p.describe_range()} ({p.doc}), "
                                        f"got {x:g}", source, field)
            out[row] = vals
        return self.derive(out) if self.derive is not None else out

    def __repr__(self) -> str:
        # the generated repr prints every Param and the Numba dispatchers
        return f"ControlLaw({self.key!r}, {self.label}, gains: {', '.join(self.gain_names)})"

    @property
    def gain_names(self) -> tuple[str, ...]:
        """Names of its gains, in the row order of the packed array."""
        return tuple(p.name for p in self.params)

    def initial_state(self, n: int) -> np.ndarray:
        """Zero internal state (integrals start empty)."""
        return np.zeros(self.states_per_joint * n)


def gain_rows(params: tuple[Param, ...], derived: tuple[str, ...] = ()) -> tuple[int, ...]:
    """Row indices of ``params`` followed by ``derived``, for unpacking into named constants.

    ``C, XI, NU = gain_rows(PARAMS)`` in a law module gives ``g[XI, i]`` the meaning of the
    gain ``Xi``; the unpacking fails at import if the names and the declaration disagree in
    number.
    """
    return tuple(range(len(params) + len(derived)))


#: The extra inputs a law may declare, in the order of :meth:`ControlLaw.input_offsets`.
INPUTS = ("q", "dq", "gravity", "coriolis", "task")
#: The kernel arguments a law may declare it reads (:attr:`ControlLaw.reads`).
READS = ("qdd", "M", "h")
#: Every signal a law can read, in the order :attr:`ControlLaw.signals` lists them, and their
#: symbols: the measured state and acceleration, the nominal model's terms, the task kinematics.
SIGNALS = ("q", "dq", "qdd", "M", "h", "G", "C", "task")
SIGNAL_LABELS = {"q": "q", "dq": "q̇", "qdd": "q̈", "M": "M̂", "h": "ĥ", "G": "Ĝ", "C": "Ĉ",
                 "task": "x, J, J̇q̇"}
_INPUT_SIGNAL = {"q": "q", "dq": "dq", "gravity": "G", "coriolis": "C", "task": "task"}


class LawWarning(UserWarning):
    """A law's own check of a run found a condition it cannot prove safe (the CLI prints it as
    one warning line)."""
#: Inputs that are not one block of ``n`` floats: each must come last in a law's ``inputs``.
VARIABLE_INPUTS = ("coriolis", "task")

#: Offsets in the ``"task"`` input's block (module docstring): the task dimension ``m``, the
#: measured ``x`` and ``J̇ q̇``, the reference ``x_d``, ``ẋ_d``, ``ẍ_d`` (3 floats each, ``m``
#: used), then ``J`` (``3 n`` floats, ``m n`` used, by rows).
T_M, T_X, T_JDQ, T_XD, T_VD, T_AD, T_J = 0, 1, 4, 7, 10, 13, 16


def input_size(name: str, n: int) -> int:
    """Floats the input ``name`` takes in ``w`` for ``n`` joints (``n × n`` for
    ``"coriolis"``, :func:`task_size` for ``"task"``, ``n`` for the others)."""
    if name == "coriolis":
        return n * n
    if name == "task":
        return task_size(n)
    return n


def task_size(n: int) -> int:
    """Floats of the ``"task"`` input for ``n`` joints (up to 3 task axes): the values, then
    the engine's scratch for the kinematics (30 floats per joint, from ``T_J + 3 n``)."""
    return T_J + 33 * n


def input_blocks(work: tuple[str, ...], inputs: tuple[str, ...]) -> tuple[int, ...]:
    """Blocks of ``w`` that hold a law's declared ``inputs``, after its own ``work`` blocks."""
    return tuple(range(len(work), len(work) + len(inputs)))


def blocks(names: tuple[str, ...]) -> tuple[int, ...]:
    """Block indices of per-joint quantities laid out in blocks of ``n`` (the states ``z``, the
    scratch ``w``): quantity ``k`` of joint ``i`` is ``z[k * n + i]``."""
    return tuple(range(len(names)))


def _as_joint_vector(v: object, n: int, source: str | None, field: str) -> np.ndarray:
    if isinstance(v, bool):
        raise ScenarioError("expected a number or a list of numbers, got a boolean", source, field)
    if isinstance(v, int | float):
        return np.full(n, float(v))
    if isinstance(v, list | tuple | np.ndarray):
        if len(v) != n or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                  for x in v):
            raise ScenarioError(f"expected a number or a list of {n} numbers (one per joint), "
                                f"got {show(v)}", source, field)
        return np.asarray(v, dtype=float)
    raise ScenarioError(f"expected a number or a list of {n} numbers, got {type(v).__name__}",
                        source, field)


# ---- shared kernel pieces -------------------------------------------------------------------

@inline_kernel
def apply_nominal_inverse_dynamics(v, Mh, hh, out):
    """``out = M̂ v + ĥ``.

    Every law here ends as ``u = b⁻¹(…)`` with ``b = M̂⁻¹`` and ``f = −M̂⁻¹ĥ``.
    """
    n = v.shape[0]
    for i in range(n):
        acc = hh[i]
        for j in range(n):
            acc += Mh[i, j] * v[j]
        out[i] = acc


@inline_kernel
def sgn(x):
    """Sign with ``sgn(0) = 0``."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@inline_kernel
def sig_pow(x, b):
    """``x^[b] = |x|^b sgn(x)`` (notation of Eq. (47))."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** b, x)


@kernel
def no_states(t, e, de, qdd_ref, qdd, z, g, w, out):
    """``zdot`` of a law without internal states."""
    return
