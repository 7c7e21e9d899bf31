"""The rooms are a stack: every ``smcarm.*`` import of a module, those inside functions and
methods and relative ones included, reaches only rooms below its own (the order:
:data:`smcarm._rooms.ROOMS`, which docs/architecture.md prints and this test compares)."""

from __future__ import annotations

import re

import pytest

from smcarm._rooms import ROOMS, SHARED, diagram, level, room_of
from test_import_cycles import ROOT, import_graph

DOC = ROOT.parents[1] / "docs" / "architecture.md"


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Each import that does not run down the stack, as ``module -> module (room -> room)``."""
    out = []
    for mod, targets in sorted(graph.items()):
        a = room_of(mod)
        for t in sorted(targets):
            b = room_of(t)
            if a != b and level(b) <= level(a):
                out.append(f"{mod} -> {t} ({a} -> {b})")
    return out


def test_every_module_is_in_a_room():
    # a new top-level module must be placed in the order, not slip through as "no room"
    assert [m for m in import_graph() if room_of(m) is None] == []


def test_the_order_names_each_room_once():
    names = [r for lv in ROOMS for r in lv]
    assert len(names) == len(set(names))
    assert ROOMS[-1] == ("shared",) and "shared" not in SHARED


def test_a_wrong_way_import_is_seen():
    g = {"smcarm.analysis.result": {"smcarm.outputs.figures"},  # up: refused
         "smcarm.engine.prepare": {"smcarm.analysis.result"},   # down: fine
         "smcarm.laws.observers": {"smcarm.plant.terms"},       # sideways: refused
         "smcarm._files": {"smcarm.errors"},                    # within the shared room: fine
         "smcarm.linalg": {"smcarm.robots.rbd"}}                # shared into a room: refused
    assert violations(g) == [
        "smcarm.analysis.result -> smcarm.outputs.figures (analysis -> outputs)",
        "smcarm.laws.observers -> smcarm.plant.terms (laws -> plant)",
        "smcarm.linalg -> smcarm.robots.rbd (shared -> robots)"]


def test_imports_run_down_the_rooms():
    bad = violations(import_graph())
    assert bad == [], "imports that run up or sideways:\n" + "\n".join(bad)


def test_the_architecture_doc_shows_the_order_the_test_enforces():
    text = DOC.read_text(encoding="utf-8")
    m = re.search(r"<!-- rooms -->\n```\n(.*?)```\n<!-- /rooms -->", text, re.S)
    assert m, "docs/architecture.md lost its rooms block"
    assert m.group(1) == diagram()


@pytest.mark.parametrize("mod, room", [
    ("smcarm", "api"), ("smcarm.cli", "cli"), ("smcarm.controller", "controller"),
    ("smcarm.engine.prepare", "engine"), ("smcarm.errors", "shared"),
    ("smcarm.studies.tuning.storage", "studies")])
def test_room_of(mod, room):
    assert room_of(mod) == room


def test_every_room_and_shared_module_exists():
    # a room renamed or removed must leave the order too, or the order states a false room
    rooms = {r for lv in ROOMS for r in lv} - {"api", "shared"}
    for name in (*rooms, *SHARED):
        assert (ROOT / f"{name}.py").is_file() or (ROOT / name / "__init__.py").is_file(), name
