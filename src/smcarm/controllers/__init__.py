"""Control laws and their registry.

Adding a law: write one module with ``PARAMS``, ``torque``, ``zdot`` and ``LAW`` (see
:mod:`smcarm.controllers.base`), then add it to ``REGISTRY`` below. Nothing else changes.
"""

from __future__ import annotations

from ..errors import ScenarioError, suggest
from . import biftsmc, ctc, nftsmc, smc
from .base import ControlLaw, Param


class LawRegistry(dict):
    """Key → :class:`ControlLaw`; a plain dict with a one-line ``repr``."""

    def __repr__(self) -> str:
        return "LawRegistry(" + ", ".join(f"{k}: {v.label}" for k, v in self.items()) + ")"


#: Name → law, in the paper's order of presentation.
REGISTRY: LawRegistry = LawRegistry(
    (law.key, law) for law in (ctc.LAW, smc.LAW, nftsmc.LAW, biftsmc.LAW)
)


def get_law(name: str, source: str | None = None, field: str | None = None) -> ControlLaw:
    """Look a law up by (case-insensitive) name, with a clear error for unknown names."""
    try:
        return REGISTRY[name.lower()]
    except KeyError:
        raise ScenarioError(f"unknown controller {name!r}; expected one of {sorted(REGISTRY)}"
                            f"{suggest(name, REGISTRY)}", source, field or "controllers") from None


__all__ = ["REGISTRY", "ControlLaw", "LawRegistry", "Param", "get_law"]
