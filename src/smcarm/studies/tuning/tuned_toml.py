"""The tuned scenario as TOML: the file's text with its tables of laws replaced by the tuned
gains, comments and layout kept."""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path

from smcarm.errors import SmcarmError

#: The fields of a scenario file that name a file of the user's: (table, key).
PATH_FIELDS = (("robot", "urdf"), ("reference", "path"))

_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise SmcarmError(f"cannot write the non-finite gain {v!r}")
        return repr(v)  # shortest round-trip form, valid TOML
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise SmcarmError(f"cannot write a gain of type {type(v).__name__}")


def replace_laws(text: str, laws: Mapping[str, Mapping]) -> str:
    """Scenario TOML ``text`` whose tables of laws are exactly ``laws``, written as
    ``[laws.<key>]`` (a file in the old spelling ``[controllers.*]`` gets the new one).

    The rest of the file (comments included) is kept as written; the new tables take the place of
    the first old one. The result is parsed back and checked.

    Raises
    ------
    SmcarmError
        The file writes its laws in a form this editor does not handle (e.g. inline).
    """
    lines = text.splitlines()
    keep, first, inside = [], None, False
    for line in lines:
        m = _HEADER.match(line)
        if m:
            head = m.group(1).strip()
            inside = any(head == t or head.startswith(t + ".") for t in ("laws", "controllers"))
            if inside and first is None:
                first = len(keep)
        if not inside:
            keep.append(line)
    block = []
    for key, gains in laws.items():
        block.append(f"[laws.{key}]")
        block += [f"{k} = {_toml_value(v)}" for k, v in gains.items()]
        block.append("")
    if first is None:
        first = len(keep)
        block.insert(0, "")
    out = "\n".join(keep[:first] + block + keep[first:]).rstrip("\n") + "\n"
    try:
        doc = tomllib.loads(out)
    except tomllib.TOMLDecodeError as err:
        raise SmcarmError(f"could not rewrite the laws of the scenario: {err}") from None
    want = {k: {g: (list(v) if isinstance(v, tuple) else v) for g, v in d.items()}
            for k, d in laws.items()}
    if doc.get("laws") != want or "controllers" in doc:
        raise SmcarmError("could not rewrite the laws of the scenario (they are not "
                          "written as [laws.<law>] or [controllers.<law>] tables)")
    return out


#: The 0.2 name of :func:`replace_laws`, kept for one release.
replace_controllers = replace_laws


def relocate_text(text: str, src: Path, dst: Path) -> str:
    """Scenario TOML ``text`` read from the folder ``src``, to be written into ``dst``: each
    relative path of :data:`PATH_FIELDS` (resolved from ``src`` by the loader) rewritten relative
    to ``dst``, so the written file names the same files from its own folder. Shipped names
    (``smcarm:…``) and absolute paths are kept; the rest of the text is kept as written.

    Raises
    ------
    SmcarmError
        A path field written in a form this editor does not handle (e.g. an inline table).
    """
    from smcarm.robots.urdf import SHIPPED_PREFIX
    from smcarm.scenario.writer import _string, file_text

    doc = tomllib.loads(text)
    todo = {}
    for table, key in PATH_FIELDS:
        v = doc.get(table, {}).get(key) if isinstance(doc.get(table), dict) else None
        if isinstance(v, str) and not v.startswith(SHIPPED_PREFIX) and not Path(v).is_absolute():
            new = file_text(Path(src) / Path(v).expanduser(), dst)
            if new != v:
                todo[table] = (key, new)
    if not todo:
        return text
    lines, table = text.splitlines(keepends=True), None
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m:
            table = m.group(1).strip()
            continue
        if table in todo:
            key, new = todo[table]
            hit = re.match(rf"^(\s*{key}\s*=\s*)(\"(?:[^\"\\]|\\.)*\"|'[^']*')(.*)$", line,
                           re.DOTALL)
            if hit:
                lines[i] = hit.group(1) + _string(new) + hit.group(3)
    out = "".join(lines)
    got = tomllib.loads(out)
    for table, (key, new) in todo.items():
        if got.get(table, {}).get(key) != new:
            raise SmcarmError(f"could not rewrite {table}.{key} of the scenario for its new folder "
                              f"(write it as {key} = \"...\" in a [{table}] table)")
    return out
