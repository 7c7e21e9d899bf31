"""smcarm: sliding-mode trajectory-tracking control of robot manipulators.

The public API a notebook needs::

    import smcarm
    sc = smcarm.paper_scenario(1, "biftsmc")
    res = smcarm.simulate(sc)
    smcarm.rms_errors(res, t0=1.0, t1=15.0)
"""

from ._version import __version__ as __version__
from .controller import Controller, ControllerState
from .controllers import REGISTRY as CONTROLLERS
from .controllers import register_law
from .errors import ScenarioError, SimulationDiverged, SmcarmError
from .metrics import metrics, rms_errors
from .result import Result, load_result
from .scenario import Scenario, SimOptions
from .scenarios import load_scenarios, paper_scenario, paper_scenarios, scenarios_from_dict
from .simulator import simulate

__all__ = [
    "CONTROLLERS", "Controller", "ControllerState", "Result", "Scenario", "ScenarioError",
    "SimOptions", "SimulationDiverged", "SmcarmError", "load_result", "load_scenarios",
    "metrics", "paper_scenario", "paper_scenarios", "register_law", "rms_errors",
    "scenarios_from_dict", "simulate",
]
