"""The README's leaderboard is generated from the committed board (leaderboards/): a test holds
the README's section equal to what :func:`smcarm.outputs.board.readme_section` makes of it."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

from smcarm.outputs.board import BEGIN, END, readme_section

ROOT = Path(__file__).resolve().parents[1]


def _section() -> tuple[str, Path]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    head = re.escape(BEGIN.split("{path}")[0])
    m = re.search(head + r"(.*?)/leaderboard\.csv", text)
    assert m, "README.md has no generated leaderboard section"
    a = m.start()
    b = text.index(END, a) + len(END)
    return text[a:b], ROOT / m.group(1)


def test_the_readme_leaderboard_is_the_committed_boards():
    section, board = _section()
    assert (board / "leaderboard.csv").is_file(), board
    assert section == readme_section(board, ROOT), (
        "README.md's leaderboard differs from the committed board: run "
        "python -c \"from smcarm.outputs.board import update_readme; "
        f"update_readme('README.md', '{board.relative_to(ROOT)}', '.')\"")


def test_the_committed_board_is_whole_and_gives_no_law_the_plants_acceleration():
    _, board = _section()
    for f in ("leaderboard.csv", "tracks.csv", "sensitivity.csv", "budget.csv",
              "robustness.csv", "index.html", "run.json", "suite.toml"):
        assert (board / f).is_file(), f
    bests = sorted(board.rglob("best.toml"))
    assert bests
    for p in bests:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
        assert doc["deployment"]["acceleration"] != "plant", p
    assert sum(p.stat().st_size for p in board.rglob("*") if p.is_file()) < 8 << 20


_PART = {"2r-case1+2r-case2": "2R", "ur5-circle": "UR5", "panda-coulomb": "Panda",
         "kinova": "Kinova"}


def test_the_readme_and_the_docs_give_the_committed_boards_wall_times():
    """The README's performance row and docs/bench.md's table of the full suite's time give
    each part's wall time and their sum as the board's run.json records them."""
    _, board = _section()
    run = json.loads((board / "run.json").read_text(encoding="utf-8"))
    parts, total = run["parts"], run["parts_seconds"]
    readme = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    row = next(ln for ln in readme if ln.startswith("| `smcarm bench`, the whole default suite"))
    for p in parts:
        assert f"{_PART['+'.join(p['scenarios'])]} {p['seconds']:.0f} s" in row, p["scenarios"]
    assert f"{total / 60:.1f} min of wall time in all" in row
    docs = (ROOT / "docs" / "bench.md").read_text(encoding="utf-8")
    section = docs[docs.index("## Time of the full suite"):docs.index("## On more machines")]
    assert f"{total / 60:.1f} min of wall time in all" in section
    for p in parts:
        line = next(ln for ln in section.splitlines()
                    if ln.startswith(f"| {' + '.join(p['scenarios'])} |"))
        assert f"| {p['seconds']:.0f} s ({p['seconds'] / 60:.1f} min) |" in line, line
