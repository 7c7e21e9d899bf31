"""The closed-loop engine: the stage logic once (:mod:`~smcarm.engine.template`), compiled per
(model, law) pair and cached on disk (:mod:`~smcarm.engine.cache`)."""
