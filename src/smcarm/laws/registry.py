"""Where control laws are found: smcarm's own, installed plugins, and laws registered at run time.

Three sources, looked up in this order of precedence (a later one cannot shadow an earlier key):

1. the laws shipped in :mod:`smcarm.laws` (origin ``"smcarm"``);
2. the entry-point group ``smcarm.laws`` of every installed distribution. An entry point names a
   :class:`~smcarm.laws.base.ControlLaw`, a module with a ``LAW`` attribute, or a sequence
   of laws; its origin is the distribution's name. Entry points are read on first use, in every
   process, so the CLI, Monte Carlo pool workers and Dask workers all see the same laws;
3. :func:`register_law` from the user's own code (origin: the law's module). Such a law lives in
   the registering process only; Monte Carlo passes the modules of these laws to its workers,
   which import them (so the module must be importable there, not ``__main__``).

A plugin that fails to load does not break smcarm: the failure is kept and shown by
``smcarm controllers``, and asking for one of its laws names the failure.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
from collections.abc import Iterator, Mapping
from types import ModuleType

from smcarm.errors import ScenarioError
from smcarm.laws import (
    abiftsmc,
    asmc,
    biftsmc,
    blsmc,
    ctc,
    itsmc,
    nftsmc,
    pdg,
    pid,
    slotine_li,
    smc,
    stsmc,
    tdc,
    tsctc,
)
from smcarm.laws.base import ControlLaw
from smcarm.laws.observers import OBSERVERS, base_of, compose, observer_key

#: Entry-point group that plugin distributions declare their laws in.
ENTRY_POINT_GROUP = "smcarm.laws"

_BUILTIN = (ctc.LAW, smc.LAW, nftsmc.LAW, biftsmc.LAW, asmc.LAW, abiftsmc.LAW, pid.LAW,
            stsmc.LAW, pdg.LAW, blsmc.LAW, tdc.LAW, itsmc.LAW, slotine_li.LAW,
            tsctc.LAW)


class _Registry(Mapping):
    """Name → law, in registration order (the paper's four first). Read-only as a mapping; laws
    are added through :func:`register_law` and entry points."""

    def __init__(self, laws):
        self._laws: dict[str, ControlLaw] = {law.key: law for law in laws}
        self._plugins_loaded = False
        self.failures: dict[str, str] = {}    # entry-point name → one-line reason
        self.runtime_modules: list[str] = []  # modules of laws given to register_law

    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for ep in md.entry_points(group=ENTRY_POINT_GROUP):
            origin = ep.dist.name if ep.dist is not None else ep.value
            try:
                for law in _laws_of(ep.load(), ep.value):
                    self._add(law, origin)
            except Exception as err:  # noqa: BLE001 - a broken plugin must not break smcarm
                self.failures[ep.name] = (f"{origin} ({ep.value}): "
                                          f"{type(err).__name__}: {err}".replace("\n", " "))

    def _add(self, law: ControlLaw, origin: str) -> ControlLaw:
        key = law.key.lower()
        old = self._laws.get(key)
        if old is not None and old.torque is law.torque and old.zdot is law.zdot:
            return old  # the same law again (a plugin's law registered by hand too)
        if old is not None and old.origin != origin:
            raise ValueError(f"law {key!r} from {origin} clashes with the one from {old.origin}")
        from dataclasses import replace

        law = replace(law, key=key, origin=origin)
        self._laws[key] = law
        return law

    def __getitem__(self, key: str) -> ControlLaw:
        self._load_plugins()
        return self._laws[key]

    def __iter__(self) -> Iterator[str]:
        self._load_plugins()
        return iter(self._laws)

    def __len__(self) -> int:
        self._load_plugins()
        return len(self._laws)

    def __repr__(self) -> str:
        self._load_plugins()
        # keys only, and laws with an observer (built on demand) counted: one short line
        plain = [k for k in self._laws if "+" not in k]
        composed = len(self._laws) - len(plain)
        return (f"LawRegistry({len(plain)} laws: " + ", ".join(plain)
                + (f"; {composed} with an observer" if composed else "") + ")")


def _laws_of(obj, where: str) -> list[ControlLaw]:
    """The laws an entry point or module designates."""
    if isinstance(obj, ModuleType):
        obj = getattr(obj, "LAW", None)
    if isinstance(obj, ControlLaw):
        return [obj]
    if isinstance(obj, list | tuple) and obj and all(isinstance(x, ControlLaw) for x in obj):
        return list(obj)
    raise TypeError(f"{where} is not a ControlLaw, a module with LAW, or a list of laws")


#: Every law this process knows, by key.
REGISTRY = _Registry(_BUILTIN)


def register_law(law: ControlLaw) -> ControlLaw:
    """Register ``law`` for the current process (and for Monte Carlo workers it starts).

    Parameters
    ----------
    law : ControlLaw
        The law; its kernels should be module-level functions of an importable module, so that
        its compiled loop can be cached on disk and worker processes can import it.

    Returns
    -------
    ControlLaw
        The registered law (its ``origin`` set to its module's name).

    Raises
    ------
    ValueError
        If a law of another origin already has that key.
    """
    REGISTRY._load_plugins()
    module = getattr(getattr(law.torque, "py_func", law.torque), "__module__", "") or ""
    registered = REGISTRY._add(law, module or "<runtime>")
    if module and module != "__main__" and module not in REGISTRY.runtime_modules:
        REGISTRY.runtime_modules.append(module)
    return registered


def import_law_modules(modules) -> None:
    """Import the modules that registered laws at run time in a parent process (workers)."""
    for m in modules:
        importlib.import_module(m)


def get_law(name: str, source: str | None = None, field: str | None = None) -> ControlLaw:
    """Look a law up by (case-insensitive) name, with a clear error for unknown names."""
    key = name.lower()
    try:
        return REGISTRY[key]
    except KeyError:
        pass
    pair = base_of(key)
    if pair is not None and pair[0] in REGISTRY:  # "biftsmc+ndob": composed on demand
        return with_observer(REGISTRY[pair[0]], pair[1], source, field)
    import difflib

    known = list(REGISTRY)
    hint = difflib.get_close_matches(key, known, n=1)
    msg = f"unknown controller {name!r}; "
    msg += f"did you mean {hint[0]!r}? " if hint else ""
    msg += f"known: {', '.join(known)}"
    if key in REGISTRY.failures:
        msg = f"controller {name!r} could not be loaded: {REGISTRY.failures[key]}"
    raise ScenarioError(msg, source, field or "controllers")


def with_observer(law: ControlLaw, kind: str, source: str | None = None,
                  field: str | None = None) -> ControlLaw:
    """``law`` with the disturbance observer ``kind`` (``"ndob"`` or ``"eso"``) fed forward,
    registered in :data:`REGISTRY` under ``"<law>+<kind>"`` (composed once; see
    :func:`smcarm.laws.observers.compose` for the composition and its errors)."""
    k = str(kind).lower()
    if k in OBSERVERS and "+" not in law.key:
        try:
            return REGISTRY[observer_key(law.key, k)]
        except KeyError:
            pass
    return REGISTRY._add(compose(law, kind, source, field), law.origin)
