"""The closed-loop engine: the stage logic once (:mod:`~smcarm.engine.template`), compiled per
model kind, with each law's kernels compiled on their own, all cached on disk
(:mod:`~smcarm.engine.cache`)."""
