"""The README's leaderboard is generated from the committed board (leaderboards/): a test holds
the README's section equal to what :func:`smcarm.outputs.board.readme_section` makes of it."""

from __future__ import annotations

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
