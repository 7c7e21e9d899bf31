"""Shipped scenario files and their loader."""

from smcarm.scenario.loader import (
    load_scenarios,
    paper_scenario,
    paper_scenarios,
    resolve_path,
    scenarios_from_dict,
    shipped_names,
    shipped_path,
)

__all__ = ["load_scenarios", "paper_scenario", "paper_scenarios", "resolve_path",
           "scenarios_from_dict", "shipped_names", "shipped_path"]
