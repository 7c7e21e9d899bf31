"""smcarm: sliding-mode trajectory-tracking control of robot manipulators.

The public API a notebook needs::

    import smcarm
    sc = smcarm.paper_scenario(1, "biftsmc")
    res = smcarm.simulate(sc)
    smcarm.rms_errors(res, t0=1.0, t1=15.0)
"""

from smcarm._version import __version__ as __version__
from smcarm.analysis.metrics import metrics, rms_errors
from smcarm.analysis.result import Result
from smcarm.controller import Controller, ControllerState
from smcarm.errors import ScenarioError, SimulationDiverged, SmcarmError
from smcarm.laws import REGISTRY as LAWS
from smcarm.laws import register_law

# Result.save / Result.plot are outputs/'s functions; importing them here fills the methods' hook
# (smcarm.analysis.result.RESULT_IO) before any module of the package runs.
from smcarm.outputs.results import load_result
from smcarm.scenario import load_scenarios, paper_scenario, paper_scenarios, scenarios_from_dict
from smcarm.scenario.core import Scenario, SimOptions
from smcarm.sim import simulate

__all__ = [
    "LAWS", "Controller", "ControllerState", "Result", "Scenario", "ScenarioError",
    "SimOptions", "SimulationDiverged", "SmcarmError", "load_result", "load_scenarios",
    "metrics", "paper_scenario", "paper_scenarios", "register_law", "rms_errors",
    "scenarios_from_dict", "simulate",
]
