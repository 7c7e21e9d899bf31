"""Writing results to disk without losing anything a user already has."""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from .errors import SmcarmError


class OutputExistsError(SmcarmError):
    """The output directory already holds files and ``force`` was not given."""


def prepare_out_dir(path: str | Path, force: bool = False) -> Path:
    """Create ``path`` (and parents); refuse a non-empty directory unless ``force``.

    With ``force`` files smcarm writes are replaced; other files in the directory are left alone.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputExistsError(f"{p}: exists and is not a directory")
    if p.is_dir() and any(p.iterdir()) and not force:
        raise OutputExistsError(f"{p}: output directory is not empty; pass --force to write "
                                "into it (files of the same name are replaced)")
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_text_atomic(path: Path, text: str) -> None:
    """Write a file through a temporary sibling and rename, so a crash never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def format_number(v: float) -> str:
    """Ten significant digits: enough to compare runs to 6 digits after a round trip."""
    return f"{v:.10g}"


def _cell(v) -> str:
    """A CSV cell: strings as they are, numbers to ten digits, missing or NaN empty."""
    if isinstance(v, str):
        return v
    if v is None or v != v:
        return ""
    return format_number(v)


def write_metrics_csv(path: Path, rows: Iterable[Mapping[str, float]], columns: list[str],
                      labels: Iterable[str]) -> None:
    """One row per controller: ``controller`` then ``columns`` (a missing or NaN value is an
    empty cell, a string is written as it is)."""
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["controller", *columns])
    for label, row in zip(labels, rows, strict=True):
        w.writerow([label, *(_cell(row.get(c)) for c in columns)])
    write_text_atomic(Path(path), buf.getvalue())
