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

Plugin modules (:data:`PLUGIN_ENV`, the CLI's ``--plugin``) carry such user code to every
process: each is imported when the registry is first used, after the entry points, and a module
that calls :func:`register_law` at import (or defines ``LAW``) makes its laws visible there.
Worker and checking processes inherit the environment variable, so they import the same modules.

A plugin that fails to load does not break smcarm: the failure is kept and shown by
``smcarm laws``, and asking for one of its laws names the failure.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import os
import re
import sys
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
#: Environment variable naming plugin modules to import in every process: module names
#: importable from ``sys.path`` or paths of ``.py`` files, separated by ``os.pathsep`` or commas.
PLUGIN_ENV = "SMCARM_PLUGINS"
_MODULE_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")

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
        self.plugin_modules: list[str] = []   # plugin modules imported (PLUGIN_ENV, --plugin)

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
        # after the entry points, which take precedence; a bad module named there is an error
        # (it was asked for by name), raised at this first use
        load_plugins(split_plugins(os.environ.get(PLUGIN_ENV, "")), PLUGIN_ENV)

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


def split_plugins(value: str) -> list[str]:
    """The plugin specs of a :data:`PLUGIN_ENV` value: separated by ``os.pathsep`` or commas,
    blanks dropped."""
    return [x.strip() for x in re.split(f"[,{re.escape(os.pathsep)}]", value) if x.strip()]


def load_plugins(specs, where: str = "--plugin") -> list[str]:
    """Import plugin modules so that the laws they register are known by name.

    Parameters
    ----------
    specs : iterable of str
        Module names importable from ``sys.path`` (``mylaws.sat``), or paths of ``.py`` files
        (``laws/pdsat.py``): the file's folder is put at the end of ``sys.path`` and the file
        imported by its stem, so that worker processes and pickled kernels find it by the same
        name.
    where : str
        Named in errors (``--plugin`` or :data:`PLUGIN_ENV`).

    Returns
    -------
    list of str
        The module names, in order. A module imported before is not imported again.

    Raises
    ------
    ScenarioError
        One line naming the spec: not a module name or ``.py`` path, a missing file, a module
        whose import fails (with the exception's first line), a path whose stem names another
        importable module, a module that neither registers a law nor defines ``LAW``.
    """
    names = []
    for spec in specs:
        name = _import_plugin(spec, where)
        if name not in REGISTRY.plugin_modules:
            REGISTRY.plugin_modules.append(name)
        names.append(name)
    return names


def _import_plugin(spec: str, where: str) -> str:
    def fail(msg: str) -> ScenarioError:
        return ScenarioError(f"plugin {spec!r}: {msg}", field=where)

    path = None
    if spec.endswith(".py"):
        path = os.path.abspath(spec)
        if not os.path.isfile(path):
            raise fail("file not found; expected a module name or the path of a .py file")
        folder, name = os.path.split(path[:-3])
        if not _MODULE_NAME.fullmatch(name) or "." in name:
            raise fail(f"the file's name {name!r} is not a Python module name (letters, "
                       "digits, _)")
    elif _MODULE_NAME.fullmatch(spec):
        name = spec
    else:
        raise fail("expected a module name importable from sys.path (a.b.c) or the path of "
                   "a .py file")
    old = sys.modules.get(name)
    if old is not None:
        if path is not None and os.path.abspath(getattr(old, "__file__", "") or "") != path:
            raise fail(f"its name {name!r} is already the module {old.__file__ or name}; "
                       "rename the file")
        return name
    if path is not None and folder not in sys.path:
        sys.path.append(folder)  # last: the folder's other files shadow no installed module
    before = set(REGISTRY._laws)
    try:
        mod = importlib.import_module(name)
    except Exception as err:  # noqa: BLE001 - any import failure of user code: one line
        first = (str(err).strip().splitlines() or [""])[0][:200]
        raise fail(f"cannot import it ({type(err).__name__}: {first})") from None
    if path is not None and os.path.abspath(getattr(mod, "__file__", "") or "") != path:
        raise fail(f"its name {name!r} is already the module {mod.__file__}; rename the file")
    if getattr(mod, "LAW", None) is not None:
        try:
            for law in _laws_of(mod, name):
                register_law(law)
        except (TypeError, ValueError) as err:
            raise fail(str(err)) from None
    elif set(REGISTRY._laws) == before:
        del sys.modules[name]  # imported for nothing: a corrected file is imported anew
        raise fail("registered no law; call smcarm.register_law(...) in it at import, or "
                   "define LAW")
    return name


def import_law_modules(modules) -> None:
    """Import the modules that registered laws at run time in a parent process (workers);
    the plugins of :data:`PLUGIN_ENV` first, which put a ``.py`` plugin's folder on
    ``sys.path``."""
    REGISTRY._load_plugins()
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
    raise ScenarioError(msg, source, field or "laws")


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


def law_of_label(label: str) -> ControlLaw | None:
    """The law a display label names (``"BIFTSMC"`` → ``biftsmc``, ``"TS-CTC"`` → ``tsctc``,
    ``"BIFTSMC+NDOB"`` → ``biftsmc+ndob``), or None when no known law has it.

    Output files name a law by its key; files of earlier versions named it by its label only,
    and this maps them back. A label is looked up as a key first (most labels are their key in
    capitals; a composed observer law is built on demand), then among the registered laws'
    labels, the first registered winning.
    """
    try:
        law = get_law(label)
    except ScenarioError:
        law = None
    if law is not None and law.label == label:
        return law
    return next((law for law in REGISTRY.values() if law.label == label), None)
