"""The search space of a tuning study (from a law's declared gain ranges, or a --space file) and
the budget its trials must meet."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from smcarm.errors import ScenarioError
from smcarm.laws.base import ControlLaw

OBJECTIVES = ("e_joint", "e_task")


BUDGET_KEYS = ("tau_max", "tv_tau")


@dataclass(frozen=True)
class Dim:
    """One searched gain: its name and range, on a log scale or not."""

    name: str
    low: float
    high: float
    log: bool


def search_space(law: ControlLaw, space: Mapping | None = None, source: str = "--space"
                 ) -> tuple[list[Dim], dict[str, float]]:
    """The searched gains of ``law`` and the gains fixed by ``space``.

    Parameters
    ----------
    law : ControlLaw
    space : mapping, optional
        Overrides: ``gain = {low = .., high = .., log = ..}`` (searched; ``log`` defaults to the
        declared one), ``gain = number`` (fixed at that value) or ``gain = false`` (not searched:
        the scenario's value). Gains it does not name keep their declared range.
    source : str
        Where ``space`` came from, for error messages.

    Raises
    ------
    ScenarioError
        Unknown gain, a range that is empty, inverted, outside the gain's allowed values, or on a
        log scale through zero.
    """
    params = {p.name: p for p in law.params}
    space = dict(space or {})
    for k in space:
        if k not in params:
            raise ScenarioError(f"not a gain of {law.label}; expected one of {sorted(params)}",
                                source, f"{law.key}.{k}")
    dims, fixed = [], {}
    for p in law.params:
        fld = f"{law.key}.{p.name}"
        spec = space.get(p.name, None if p.tune is None else {})
        if spec is None or spec is False:
            continue
        if isinstance(spec, int | float) and not isinstance(spec, bool):
            if not p.ok(float(spec)):
                raise ScenarioError(f"expected a value in {p.describe_range()} ({p.doc}), got "
                                    f"{float(spec):g}", source, fld)
            fixed[p.name] = float(spec)
            continue
        if not isinstance(spec, Mapping):
            raise ScenarioError("expected {low = .., high = .., log = ..}, a number or false",
                                source, fld)
        for k in spec:
            if k not in ("low", "high", "log"):
                raise ScenarioError("unknown key; expected low, high, log", source, f"{fld}.{k}")
        if p.tune is None and not ("low" in spec and "high" in spec):
            raise ScenarioError("this gain has no declared range: give low and high", source,
                                fld)
        low = spec.get("low", p.tune[0] if p.tune else None)
        high = spec.get("high", p.tune[1] if p.tune else None)
        log = spec.get("log", p.log)
        for k, v in (("low", low), ("high", high)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ScenarioError("expected a finite number", source, f"{fld}.{k}")
        if not isinstance(log, bool):
            raise ScenarioError("expected true or false", source, f"{fld}.log")
        low, high = float(low), float(high)
        if not low < high:
            raise ScenarioError(f"empty or inverted range [{low:g}, {high:g}]", source, fld)
        if not (p.ok(low) and p.ok(high)):
            raise ScenarioError(f"range [{low:g}, {high:g}] leaves the allowed values "
                                f"{p.describe_range()} ({p.doc})", source, fld)
        if log and low <= 0:
            raise ScenarioError(f"a log-scale range needs low > 0, got {low:g}", source, fld)
        dims.append(Dim(p.name, low, high, log))
    if not dims:
        raise ScenarioError(f"nothing to search: every gain of {law.label} is fixed", source,
                            law.key)
    return dims, fixed


def load_space(path: str | Path, law: ControlLaw) -> dict:
    """Read a search-space TOML file for ``law``.

    The file holds either the overrides directly (``xi1 = {low = 1, high = 500}``) or one table
    per law (``[biftsmc]``), so that one file serves :func:`compare_tuned`.
    """
    from smcarm.laws import REGISTRY
    from smcarm.scenario.loader import _read_toml

    doc = _read_toml(Path(path), str(path))
    if any(k in REGISTRY for k in doc):
        for k in doc:
            if k not in REGISTRY:
                raise ScenarioError(f"expected tables named after laws {sorted(REGISTRY)}",
                                    str(path), k)
        doc = doc.get(law.key, {})
    search_space(law, doc, str(path))  # validate here, naming the file
    return doc


def parse_budget(text: str | Mapping | None) -> dict[str, float]:
    """``"tau_max=100,tv_tau=500"`` (or a mapping) → ``{"tau_max": 100.0, "tv_tau": 500.0}``."""
    if text is None:
        return {}
    if isinstance(text, Mapping):
        items = list(text.items())
    else:
        items = []
        for part in filter(None, (s.strip() for s in str(text).split(","))):
            k, eq, v = part.partition("=")
            if not eq:
                raise ScenarioError(f"expected KEY=VALUE, got {part!r}", "--budget")
            items.append((k.strip(), v.strip()))
    out = {}
    for k, v in items:
        if k not in BUDGET_KEYS:
            raise ScenarioError(f"unknown budget key; expected one of {list(BUDGET_KEYS)}",
                                "--budget", k)
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ScenarioError(f"expected a number, got {v!r}", "--budget", k) from None
        if not (math.isfinite(x) and x > 0):
            raise ScenarioError(f"expected a number > 0, got {x:g}", "--budget", k)
        out[k] = x
    return out
