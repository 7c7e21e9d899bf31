"""Rigid-body models: data plus compiled functions over it.

A :class:`~smcarm.robots.base.RobotModel` holds parameters and the kernels that evaluate
``M(q)`` and the bias ``C(q, q̇) q̇ + G(q)``. Controllers and the simulator see a robot only through
those two kernels.
"""

from smcarm.robots.base import RobotModel
from smcarm.robots.planar2r import PAPER_2R_PARAMS, planar2r

__all__ = ["RobotModel", "planar2r", "PAPER_2R_PARAMS"]
