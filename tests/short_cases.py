"""Shipped scenarios shortened for tests that run many closed loops (tuning trials)."""

from __future__ import annotations

from pathlib import Path

from smcarm.scenario import shipped_path


def short_case(tmp_path: Path, name: str = "case1-short.toml", src: str = "paper-case1") -> Path:
    """Paper case 1 (or ``src``) with t_end = 3 s and the window [1, 3] s, written as a file."""
    text = shipped_path(src).read_text()
    text = text.replace("t_end = 15.0", "t_end = 3.0").replace("window = [1.0, 15.0]",
                                                               "window = [1.0, 3.0]")
    p = tmp_path / name
    p.write_text(text)
    return p
