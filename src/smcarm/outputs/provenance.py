"""What made an output folder: the command, versions, git commit and seeds (``run.json``)."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

from smcarm.outputs.atomic import write_text_atomic


def git_commit() -> str | None:
    """The commit of smcarm's source checkout, or ``None`` (an installed wheel, no git)."""
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


def _git_dirty() -> bool:
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "."],
                             cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0 and bool(out.stdout.strip())


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except Exception:  # noqa: BLE001 - an optional library that fails to import is absent
        return None
    return str(getattr(mod, "__version__", None) or "") or None


def provenance(command: Sequence[str] | None = None, seeds: Mapping | None = None,
               **extra) -> dict:
    """What produced an output folder: versions, commit, date, command line and seeds."""
    from smcarm._version import __version__

    info: dict = {"smcarm": __version__}
    commit = git_commit()
    if commit:
        info["git_commit"] = commit
        if _git_dirty():
            info["git_dirty"] = True  # the checkout had uncommitted changes
    info["python"] = platform.python_version()
    for mod in ("numpy", "numba", "matplotlib"):
        info[mod] = _version(mod)
    pin = _version("pinocchio") if _importable("pinocchio") else None
    if pin:
        info["pinocchio"] = pin
    info["date_utc"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    info["command"] = list(sys.argv if command is None else command)
    info["seeds"] = dict(seeds or {})
    info.update(extra)
    return info


def _importable(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def write_run_json(folder: Path, command: Sequence[str] | None = None,
                   seeds: Mapping | None = None, **extra) -> Path:
    """``folder/run.json``: :func:`provenance` as JSON."""
    info = provenance(command, seeds, **extra)
    return write_text_atomic(folder / "run.json", json.dumps(info, indent=1, default=str) + "\n")
