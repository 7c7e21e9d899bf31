"""The rooms of the package, top to bottom: a module imports only rooms on lower levels.

This is the one statement of the order. tests/test_rooms.py holds every ``smcarm.*`` import to
it (those inside functions included), and docs/architecture.md prints :func:`diagram`.
"""

from __future__ import annotations

#: The small modules every room may use; they import none of the rooms (only each other).
SHARED = ("errors", "_files", "_jit", "_numba", "linalg", "_version", "_stdio", "_procs",
          "_rooms")

#: Levels, top to bottom; rooms on one level do not import each other. ``api`` is the
#: package's ``__init__`` (the public names); the others are subpackages or top-level modules.
ROOMS: tuple[tuple[str, ...], ...] = (
    ("cli",),
    ("studies",),
    ("api",),
    ("sim",),
    ("controller",),
    ("scenario",),
    ("engine", "outputs"),
    ("laws", "plant"),
    ("robots",),
    ("analysis",),
    ("shared",),
)


def room_of(module: str) -> str | None:
    """The room of a dotted module name inside ``smcarm`` (None: not placed in the order)."""
    parts = module.split(".")
    if parts[0] != "smcarm":
        return None
    if len(parts) == 1:
        return "api"
    if parts[1] in SHARED:
        return "shared"
    return parts[1] if any(parts[1] in lv for lv in ROOMS) else None


def level(room: str) -> int:
    """The depth of ``room`` in :data:`ROOMS` (0: the top)."""
    return next(i for i, lv in enumerate(ROOMS) if room in lv)


def diagram() -> str:
    """The order as the text block docs/architecture.md shows (one level a line)."""
    names = {"api": "api (__init__)", "shared": " | ".join(SHARED) + "  (shared)"}
    lines = []
    for i, lv in enumerate(ROOMS):
        if i:
            lines.append("  ▼")
        lines.append(" | ".join(names.get(r, r) for r in lv))
    return "\n".join(lines) + "\n"
