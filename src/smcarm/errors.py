"""Exceptions that smcarm raises for user errors and failed runs.

User errors (a bad scenario file, an unreachable path) are :class:`ScenarioError`; the CLI prints
their one-line message and exits with status 2. A closed loop that blows up raises
:class:`SimulationDiverged` carrying the time and state where it was stopped.
"""

from __future__ import annotations

import difflib
import reprlib
from collections.abc import Iterable

import numpy as np


class SmcarmError(Exception):
    """Base class of every error smcarm raises on purpose."""


class PhysicsWarning(UserWarning):
    """A model is usable but not physically consistent (a link's principal moments break the
    triangle inequality); the CLI prints it as one warning line."""


class DeprecatedSpelling(FutureWarning):
    """An old spelling still accepted for one release (``[controllers.*]`` tables,
    ``--controllers``, ``smcarm controllers``); the CLI prints it as one line on stderr.
    Python shows a warning once per place and message, so a loop over one file says it once."""


class WorkerDied(SmcarmError):
    """A worker process of a Monte Carlo campaign died (killed, out of memory); the rows
    written so far are kept and ``--resume`` finishes the campaign."""


class ScenarioError(SmcarmError, ValueError):
    """A scenario (file or object) is invalid.

    Parameters
    ----------
    message : str
        What was expected.
    source : str, optional
        File the value came from (or ``"<scenario>"`` for objects built in Python).
    field : str, optional
        Dotted path of the offending field, e.g. ``"laws.biftsmc.kappa"``.
    """

    def __init__(self, message: str, source: str | None = None, field: str | None = None):
        self.message = message
        self.source = source
        self.field = field
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = []
        if self.source:
            where.append(str(self.source))
        if self.field:
            where.append(f"field '{self.field}'")
        prefix = ": ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


class StorageError(ScenarioError):
    """A tuning storage cannot be opened, or failed mid-study (named as ``--storage``): a
    missing driver, a damaged file, a server that refuses or drops the connection. It is the
    machinery's, not a law's: a bench stops on it (exit 2) rather than table it as the law's
    result, and ``--resume`` goes on once the storage answers again."""


class _Plain(reprlib.Repr):
    """``reprlib`` with NumPy values shown as plain numbers and bounded depth and length."""

    def __init__(self, limit: int):
        super().__init__()
        self.maxlevel, self.maxlist, self.maxtuple, self.maxdict = 3, 6, 6, 4
        self.maxstring, self.maxother, self.maxlong = limit, limit, 24
        self.limit = limit

    def repr1(self, x, level):
        if isinstance(x, np.ndarray):
            x = x.tolist()
        elif isinstance(x, np.generic):
            x = x.item()
        if isinstance(x, float):
            return f"{x:g}"
        return super().repr1(x, level)


def show(value: object, limit: int = 60) -> str:
    """``value`` for a one-line message: plain numbers (``1.5``, not ``np.float64(1.5)``), long
    lists, deep nesting and huge integers shortened, at most about ``limit`` characters."""
    text = _Plain(limit).repr(value)
    return text if len(text) <= limit + 8 else text[:limit] + "..."


def suggest(name: str, choices: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``choices`` (difflib), else ``""``."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class SimulationDiverged(SmcarmError, RuntimeError):
    """The closed loop left the finite, bounded region and was stopped.

    Attributes
    ----------
    t : float
        Time of the last finite state [s].
    q, dq : ndarray
        Joint positions [rad] and velocities [rad/s] at ``t``.
    """

    def __init__(self, t: float, q: np.ndarray, dq: np.ndarray, label: str = ""):
        self.t = float(t)
        self.q = np.asarray(q, dtype=float)
        self.dq = np.asarray(dq, dtype=float)
        self.label = label
        super().__init__(self.__str__())

    def __str__(self) -> str:
        lab = f"{self.label}: " if self.label else ""
        fmt = lambda a: "[" + ", ".join(f"{v:.4g}" for v in a) + "]"  # noqa: E731
        return (f"{lab}simulation diverged at t = {self.t:.4f} s "
                f"(q = {fmt(self.q)} rad, dq = {fmt(self.dq)} rad/s)")
