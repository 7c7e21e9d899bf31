"""The records :func:`smcarm.engine.template.loop` takes, as named tuples (Numba types them by
field, and their order is the loop's unpacking order). :mod:`smcarm.engine.prepare` fills them
(:meth:`~smcarm.engine.prepare.PreparedRun.loop_args`) and the template's ``loop_batch`` builds
them per draw; this module imports nothing of the package, so that the template can.
"""

from collections import namedtuple

PlantRecord = namedtuple("PlantRecord", "q0 dq0 h nsteps A b c E p_true fric qmax dqmax")
ControlRecord = namedtuple("ControlRecord", "z0 p_nom nom_scale gains wsize inp hold tau_limit")
ExogenousRecord = namedtuple("ExogenousRecord", "ref dist")
DeploymentRecord = namedtuple("DeploymentRecord", "dep_i dep_f noise")
OutputRecord = namedtuple("OutputRecord", "q dq z tau qdd fric dist err")
