"""Numbers as smcarm writes them in tables: ten significant digits, and the metrics CSV."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping
from pathlib import Path

from smcarm.outputs.atomic import write_text_atomic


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
                      laws: Iterable[tuple[str, str]]) -> None:
    """One row per law: ``law`` (its registry key), ``label`` (its display name), then
    ``columns`` (a missing or NaN value is an empty cell, a string is written as it is).

    Parameters
    ----------
    path : Path
        The CSV to write (atomically).
    rows : iterable of mapping
        Column → value, one per law.
    columns : list of str
        The columns after ``law, label``.
    laws : iterable of (str, str)
        ``(key, label)`` of each row's law, in the order of ``rows``.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["law", "label", *columns])
    for (key, label), row in zip(laws, rows, strict=True):
        w.writerow([key, label, *(_cell(row.get(c)) for c in columns)])
    write_text_atomic(Path(path), buf.getvalue())
