"""The closed-loop engine: the stage logic once (:mod:`~smcarm.engine.template`), compiled per
model kind, with each law's kernels compiled on their own, all cached on disk
(:mod:`~smcarm.engine.cache`)."""

from smcarm.engine.cache import import_generated, importable
from smcarm.laws.observers import use_module_writer

# An observer composes a law's kernels into a generated module that the engine's cache writes
# and imports; the law room reaches it only through this registration (tests/test_rooms.py).
use_module_writer(import_generated, importable)
