"""Disturbance observers composable with any control law (the paper's Remark 3).

The lumped disturbance acts at acceleration level. Every law's torque defines its commanded
acceleration ``v = M̂⁻¹(τ − ĥ)``; the plant then gives ``q̈ = v + D``, and in error coordinates
``ë = a + D`` with ``a = v − q̈_ref``. An observer estimates ``D̂`` from ``ė`` and ``a`` alone (no
acceleration measurement) and the composed law feeds it forward, ``v ← v − D̂`` i.e.
``τ ← τ − M̂ D̂``, so the law's own robust term only has to cover ``D − D̂``.

Observers, per joint:

* ``"ndob"``: the nonlinear disturbance observer of W.-H. Chen, D. J. Ballance,
  P. J. Gawthrop and J. O'Reilly, "A nonlinear disturbance observer for robotic manipulators",
  IEEE Trans. Ind. Electron. 47(4) (2000), in its acceleration-level form: ``D̂ = z + p(ė)``
  with ``p = l ė`` and ``ż = −l z − l (p + a)``. Then ``D̂̇ = ż + l ë = l (D − D̂)``: the
  estimation error obeys ``d/dt(D − D̂) = Ḋ − l (D − D̂)`` (first order, rate ``l``).
* ``"eso"``: the linear extended state observer (J. Han, "From PID to active disturbance
  rejection control", IEEE Trans. Ind. Electron. 56(3) (2009); bandwidth parameterisation of
  Z. Gao, "Scaling and bandwidth-parameterization based controller tuning", ACC 2003):
  ``x̂1 ≈ ė``, ``x̂2 ≈ D``, ``x̂1' = a + x̂2 + 2ω0 (ė − x̂1)``, ``x̂2' = ω0² (ė − x̂1)``; the
  error ``(ė − x̂1, D − x̂2)`` has a double pole at ``−ω0``.

Composition (:func:`with_observer`): the composed law's gains are the observer's rows first,
then the base law's packed rows (its declared gains and derived constants, so that ``g[NG:]``
is exactly what the base kernels expect, as in ``abiftsmc``); its states are the base law's
followed by the observer's, its scratch the observer's blocks followed by the base law's (then
the base law's inputs, where the base kernels expect them, and the solve's scratch). The
composed kernels call the base kernels on those slices. They live in a small module generated
per (law, observer) pair in the engine's cache directory, importing the base kernels by name,
so that the closed loop is cached on disk like every other law's (:mod:`smcarm.engine.cache`,
which :mod:`smcarm.engine` registers here through :func:`use_module_writer`: a law never
imports the engine). ``get_law("biftsmc+ndob")`` builds the pair on demand, in any process
(Monte Carlo workers included).

The observer's states start at zero: the NDOB's ``D̂(0) = l ė(0)``, the ESO's ``x̂1(0) = 0``
(a start-up transient when the arm does not start on the reference velocity).
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import dataclass

import numpy as np

from smcarm._jit import inline_kernel
from smcarm.errors import ScenarioError, suggest
from smcarm.laws.base import READS, ControlLaw, Param
from smcarm.linalg import lu_solve

#: Scratch per joint of every observer: the memo of ``a`` keyed by ``(t, e, ė)``, and ``D̂``.
OBS_WORK = ("memo_t", "memo_e", "memo_de", "memo_a", "dhat")
W_T, W_E, W_DE, W_A, W_DHAT = range(len(OBS_WORK))


@dataclass(frozen=True, repr=False)
class ObservedLaw(ControlLaw):
    """A law composed with an observer (:func:`with_observer`): its scratch ``w`` also holds,
    after the inputs' blocks, the :func:`scratch_size` floats of the feed-forward's solve."""

    def work_size(self, n: int) -> int:
        """Length of ``w`` for ``n`` joints: the law's blocks, then the solve's scratch."""
        return super().work_size(n) + scratch_size(n)


@dataclass(frozen=True)
class Observer:
    """One disturbance observer: its gains, its states per joint and its kernels' names here."""

    key: str
    label: str
    params: tuple[Param, ...]
    states: tuple[str, ...]
    doc: str


OBSERVERS = {
    "ndob": Observer("ndob", "NDOB", (
        Param("l", "NDOB gain l: the estimation error decays at rate l (Chen et al. 2000)",
              unit="1/s", tune=(1.0, 1e3)),), ("ndob_z",),
        "nonlinear disturbance observer, Chen, Ballance, Gawthrop, O'Reilly (2000)"),
    "eso": Observer("eso", "ESO", (
        Param("omega0", "ESO bandwidth ω0: double error pole at −ω0 (Gao 2003)",
              unit="rad/s", tune=(1.0, 1e3)),), ("eso_x1", "eso_x2"),
        "linear extended state observer, Han (2009), bandwidth after Gao (2003)"),
}


# ---- observer kernels (per joint; zo: the observer's states, g[0]: its gain) ---------------

@inline_kernel
def ndob_estimate(zo, de, g, i, n):
    """``D̂ = z + l ė``."""
    return zo[i] + g[0, i] * de[i]


@inline_kernel
def ndob_rates(zo, de, a, g, i, n, out):
    """``ż = −l z − l (l ė + a)``."""
    lg = g[0, i]
    out[i] = -lg * zo[i] - lg * (lg * de[i] + a)


@inline_kernel
def eso_estimate(zo, de, g, i, n):
    """``D̂ = x̂2``."""
    return zo[n + i]


@inline_kernel
def eso_rates(zo, de, a, g, i, n, out):
    """``x̂1' = a + x̂2 + 2ω0 (ė − x̂1)``, ``x̂2' = ω0² (ė − x̂1)``."""
    w0 = g[0, i]
    err = de[i] - zo[i]
    out[i] = a + zo[n + i] + 2.0 * w0 * err
    out[n + i] = w0 * w0 * err


# ---- shared pieces of the composed kernels ---------------------------------------------------

def scratch_size(n: int) -> int:
    """Floats of scratch :func:`feed_forward` needs for ``n`` joints (``M̂``'s copy for the
    solve, its right-hand side and solution); a composed law's ``w`` ends with them."""
    return n * n + 2 * n


@inline_kernel
def feed_forward(t, e, de, qdd_ref, Mh, hh, wo, sw, out):
    """Turn the base torque ``out`` into ``out − M̂ D̂`` (``D̂`` in ``wo``) and remember
    ``a = M̂⁻¹(out_base − ĥ) − D̂ − q̈_ref`` for the ``zdot`` call of the same stage, keyed by
    ``(t, e, ė)`` (a miss there gives NaN rates: the run stops as diverged, never silently).
    ``sw``: :func:`scratch_size` floats for the solve (views of it, so nothing is allocated
    per call)."""
    n = e.shape[0]
    A = sw[:n * n].reshape((n, n))
    r = sw[n * n:n * n + n]
    v = sw[n * n + n:n * n + 2 * n]
    for i in range(n):
        r[i] = out[i] - hh[i]
        for j in range(n):
            A[i, j] = Mh[i, j]
    if not lu_solve(A, r, v):
        for i in range(n):
            v[i] = np.nan
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Mh[i, j] * wo[W_DHAT * n + j]
        out[i] -= acc
    for i in range(n):
        wo[W_T * n + i] = t
        wo[W_E * n + i] = e[i]
        wo[W_DE * n + i] = de[i]
        wo[W_A * n + i] = v[i] - wo[W_DHAT * n + i] - qdd_ref[i]


@inline_kernel
def recall_a(t, e, de, wo, i, n):
    """``a`` of joint ``i`` remembered by :func:`feed_forward`, NaN if the inputs differ."""
    if wo[W_T * n + i] == t and wo[W_E * n + i] == e[i] and wo[W_DE * n + i] == de[i]:
        return wo[W_A * n + i]
    return np.nan


_SOURCE = '''"""Generated by smcarm.laws.observers: {base_key} + {obs_key}; deletable."""
from smcarm._jit import kernel
from smcarm.laws.observers import feed_forward, recall_a
from smcarm.laws.observers import {obs_key}_estimate as estimate
from smcarm.laws.observers import {obs_key}_rates as rates
from {t_mod} import {t_name} as base_torque
from {z_mod} import {z_name} as base_zdot

NG = {ng}    # observer gain rows, before the base law's
NZB = {nzb}  # base states per joint, before the observer's
NWO = {nwo}  # observer scratch per joint, before the base law's (whose declared inputs, if
             # any, the engine writes after all of the composed law's scratch: where the base
             # expects them, right after its own); the solve's scratch ends w (scratch_size)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    n = e.shape[0]
    base_torque(t, e, de, qdd_ref, z[:NZB * n], Mh, hh, g[NG:], w[NWO * n:], out)
    zo = z[NZB * n:]
    wo = w[:NWO * n]
    for i in range(n):
        wo[{w_dhat} * n + i] = estimate(zo, de, g, i, n)
    feed_forward(t, e, de, qdd_ref, Mh, hh, wo, w[w.shape[0] - n * n - 2 * n:], out)


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    n = e.shape[0]
    base_zdot(t, e, de, qdd_ref, qdd, z[:NZB * n], g[NG:], w[NWO * n:], out[:NZB * n])
    zo = z[NZB * n:]
    wo = w[:NWO * n]
    oo = out[NZB * n:]
    for i in range(n):
        rates(zo, de, recall_a(t, e, de, wo, i, n), g, i, n, oo)
'''


#: How the composed kernels' module is written and imported, and how a kernel's import name is
#: found: the engine's compiled-code cache, which registers itself here when it is imported
#: (:mod:`smcarm.engine`), so that this module imports nothing above ``laws/``.
_MODULE_WRITER: dict[str, object] = {}


def use_module_writer(import_generated, importable) -> None:
    """Register the engine's ``import_generated(modname, source)`` and ``importable(fn)``
    (:mod:`smcarm.engine.cache`): what :func:`compose` writes and imports its kernels with."""
    _MODULE_WRITER.update(import_generated=import_generated, importable=importable)


def _kernel_module(base: ControlLaw, obs: Observer):
    """The generated module of the composed kernels (written once into the cache directory)."""
    if not _MODULE_WRITER:  # smcarm/__init__ imports the engine, so only a broken install
        raise RuntimeError("smcarm.engine is not imported: it writes an observer's kernels")
    import_generated, importable = (_MODULE_WRITER["import_generated"],
                                    _MODULE_WRITER["importable"])
    where = [importable(base.torque), importable(base.zdot)]
    if not all(where):
        raise ScenarioError(f"law {base.key!r} cannot take an observer: its kernels are not "
                            "importable by name (define them at module level of a module)")
    (t_mod, t_name), (z_mod, z_name) = where
    src = _SOURCE.format(base_key=base.key, obs_key=obs.key, t_mod=t_mod, t_name=t_name,
                         z_mod=z_mod, z_name=z_name, ng=len(obs.params),
                         nzb=base.states_per_joint, nwo=len(OBS_WORK), w_dhat=W_DHAT)
    modname = "smcarm_obs_" + hashlib.sha1(src.encode()).hexdigest()[:20]
    if modname in sys.modules:
        return sys.modules[modname]
    return import_generated(modname, src)  # importable by name: the loop's disk cache needs it


def observer_key(law_key: str, kind: str) -> str:
    """Registry key of ``law`` with observer ``kind``: ``"biftsmc+ndob"``."""
    return f"{law_key.lower()}+{kind.lower()}"


def compose(law: ControlLaw, kind: str, source: str | None = None,
            field: str | None = None) -> ControlLaw:
    """``law`` with the disturbance observer ``kind`` (``"ndob"`` or ``"eso"``) fed forward.

    Parameters
    ----------
    law : ControlLaw
        The base law; its kernels must be importable by name (every shipped law's are).
    kind : str
        Key of :data:`OBSERVERS`.
    source, field : str, optional
        Where ``kind`` was read, for the error message.

    Returns
    -------
    ControlLaw
        The composed law, key ``"<law>+<kind>"``, label ``"<LABEL>+<KIND>"``, not registered
        (:func:`smcarm.laws.with_observer` registers it, so that
        :func:`~smcarm.laws.get_law` finds it).
        Gains: the observer's (``l`` or ``omega0``), then the base law's; states: the base
        law's, then the observer's.

    Raises
    ------
    ScenarioError
        Unknown observer, a base law that already has an observer or whose gain names clash.
    """
    k = str(kind).lower()
    field = field or f"laws.{law.key}.observer"
    if k not in OBSERVERS:
        raise ScenarioError(f"unknown observer {kind!r}{suggest(k, OBSERVERS)}; known: "
                            f"{', '.join(OBSERVERS)}", source, field)
    if "+" in law.key:
        raise ScenarioError(f"law {law.key!r} already has an observer", source, field)
    obs = OBSERVERS[k]
    key = observer_key(law.key, k)
    clash = {p.name for p in obs.params} & {p.name for p in law.params}
    if clash:
        raise ScenarioError(f"observer {k!r}'s gain {sorted(clash)[0]!r} clashes with a gain "
                            f"of {law.label}", source, field)
    mod = _kernel_module(law, obs)
    ng = len(obs.params)
    base_derive = law.derive

    def derive(g, _bd=base_derive, _ng=ng):
        return np.vstack([g[:_ng], _bd(g[_ng:])])

    def validate(_law, g, period, nominal, q0, source=None, _base=law, _ng=ng):
        # the base law's own checks, on its rows of the gains (its key names the field)
        _base.validate(_base, g[_ng:], period, nominal, q0, source)

    composed = ObservedLaw(
        key, f"{law.label}+{obs.label}", obs.params + law.params,
        law.states + obs.states, mod.torque, mod.zdot,
        f"{law.equations}; {obs.doc}, fed forward as τ − M̂ D̂",
        derive=derive if base_derive is not None else None, derived=law.derived,
        switching=law.switching, work=tuple(f"{k}.{x}" for x in OBS_WORK) + law.work,
        inputs=law.inputs,
        # the observer reads M̂ and ĥ (its commanded acceleration), the base law what it reads
        reads=tuple(x for x in READS if x in law.reads or x in ("M", "h")),
        validate=validate if law.validate is not None else None)
    return composed


def base_of(key: str) -> tuple[str, str] | None:
    """``(law, observer)`` of a composed key (``"biftsmc+ndob"``), None for a plain key."""
    if key.count("+") != 1:
        return None
    law, kind = key.lower().split("+")
    return (law, kind) if kind in OBSERVERS else None
