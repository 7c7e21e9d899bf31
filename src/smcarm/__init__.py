"""smcarm: sliding-mode trajectory-tracking control of robot manipulators.

The public API a notebook needs::

    import smcarm
    sc = smcarm.paper_scenario(1, "biftsmc")
    res = smcarm.simulate(sc)
    smcarm.rms_errors(res, t0=1.0, t1=15.0)
"""

from smcarm._version import __version__ as __version__
from smcarm.analysis.metrics import metrics, rms_errors
from smcarm.analysis.result import Result, load_result
from smcarm.controller import Controller, ControllerState
from smcarm.engine.simulator import simulate
from smcarm.errors import ScenarioError, SimulationDiverged, SmcarmError
from smcarm.laws import REGISTRY as LAWS
from smcarm.laws import register_law
from smcarm.scenario import load_scenarios, paper_scenario, paper_scenarios, scenarios_from_dict
from smcarm.scenario.core import Scenario, SimOptions

__all__ = [
    "LAWS", "Controller", "ControllerState", "Result", "Scenario", "ScenarioError",
    "SimOptions", "SimulationDiverged", "SmcarmError", "load_result", "load_scenarios",
    "metrics", "paper_scenario", "paper_scenarios", "register_law", "rms_errors",
    "scenarios_from_dict", "simulate",
]
