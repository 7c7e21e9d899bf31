"""Control laws and their registry.

Adding a law: write one module with ``PARAMS``, ``torque``, ``zdot`` and ``LAW`` (see
:mod:`smcarm.laws.base` and docs/own-law.md). Ship it inside smcarm (add it to
``registry._BUILTIN``), in your own package (entry-point group ``smcarm.laws``), or call
:func:`register_law` from your code. The engine never changes.
"""

from __future__ import annotations

from smcarm.laws.base import ControlLaw, Param
from smcarm.laws.observers import OBSERVERS
from smcarm.laws.registry import ENTRY_POINT_GROUP, REGISTRY, get_law, register_law, with_observer

__all__ = ["ENTRY_POINT_GROUP", "OBSERVERS", "REGISTRY", "ControlLaw", "Param", "get_law",
           "register_law", "with_observer"]
