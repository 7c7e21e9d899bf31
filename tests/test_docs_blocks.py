"""Every ```python block of README.md and docs/*.md runs.

Each file's blocks run in order in one namespace, in a fresh process (a law a page registers, a
path it adds, stay there) whose working folder is an empty temporary one. Two markers, an HTML
comment on the line right before a block's opening fence (invisible on the rendered page), say
what the test does with it:

- ``<!-- no-run: REASON -->``: the block is not run (it needs what this machine has not: your
  robot, a cluster). The test counts these and keeps them few (:data:`MAX_NO_RUN`).
- ``<!-- setup: COMMAND -->``: the shell command runs first, in the same folder (e.g. the
  ``smcarm run`` whose output folder the block reads).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Blocks of all pages together that may be marked no-run.
MAX_NO_RUN = 2

_FENCE = re.compile(r"^```python\s*$")
_MARK = re.compile(r"^<!--\s*(no-run|setup):\s*(.*?)\s*-->\s*$")

_RUNNER = r"""
import json, subprocess, sys, traceback
for b in json.loads(sys.stdin.read()):
    if b["setup"]:
        p = subprocess.run(b["setup"], shell=True, capture_output=True, text=True)
        if p.returncode:
            sys.exit(f"{b['where']}: setup {b['setup']!r} failed: {p.stderr[-2000:]}")
    try:
        exec(compile(b["code"], b["where"], "exec"), globals())
    except BaseException:
        traceback.print_exc()
        sys.exit(f"{b['where']}: the block failed")
"""


def blocks(page: Path) -> list[dict]:
    """The page's python blocks: code, where (``file:line``), its marker and argument."""
    lines = page.read_text(encoding="utf-8").splitlines()
    out, i = [], 0
    while i < len(lines):
        if _FENCE.match(lines[i]):
            prev = lines[i - 1] if i else ""
            m = _MARK.match(prev.strip())
            start = i + 1
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                i += 1
            out.append({"code": "\n".join(lines[start:i]) + "\n",
                        "where": f"{page.relative_to(ROOT)}:{start + 1}",
                        "mark": m.group(1) if m else None, "arg": m.group(2) if m else ""})
        i += 1
    return out


def test_markers_are_few_and_give_a_reason():
    marked = [b for p in PAGES for b in blocks(p) if b["mark"]]
    no_run = [b for b in marked if b["mark"] == "no-run"]
    assert all(b["arg"] for b in marked), [b["where"] for b in marked if not b["arg"]]
    assert len(no_run) <= MAX_NO_RUN, [b["where"] for b in no_run]
    assert sum(len(blocks(p)) for p in PAGES) - len(no_run) >= 5  # most blocks do run


@pytest.mark.slow  # a process per page; the figures its blocks draw take most of its seconds
@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p)], ids=lambda p: p.name)
def test_page_blocks_run(page, tmp_path, sta_site):
    todo = [{"code": b["code"], "where": b["where"],
             "setup": b["arg"] if b["mark"] == "setup" else ""}
            for b in blocks(page) if b["mark"] != "no-run"]
    if not todo:
        pytest.skip(f"every block of {page.name} is marked no-run")
    # the worktree's smcarm first, then the example plugin (docs/own-law.md imports it)
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(sta_site),
                                          os.environ.get("PYTHONPATH", "")])}
    p = subprocess.run([sys.executable, "-c", _RUNNER], input=json.dumps(todo), text=True,
                       capture_output=True, cwd=tmp_path, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-4000:]
