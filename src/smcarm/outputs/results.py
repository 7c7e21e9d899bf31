"""A :class:`~smcarm.analysis.result.Result` as a file and as a figure: :func:`save_result`,
:func:`load_result` (the NPZ format of docs/outputs.md) and :func:`plot_result`.

Importing this module fills :data:`smcarm.analysis.result.RESULT_IO`, so that
:meth:`Result.save` and :meth:`Result.plot` call these functions while analysis/ imports nothing
above it; ``smcarm/__init__`` imports it, so every ``import smcarm…`` has them.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from smcarm._files import read_regular
from smcarm.analysis.result import RESULT_IO, SIGNALS, Result
from smcarm.errors import SmcarmError
from smcarm.outputs.atomic import write_bytes_atomic

#: Format version of :func:`save_result` files (docs/outputs.md).
NPZ_FORMAT = 1


def save_result(result: Result, path) -> Path:
    """Write the time series and labels to an NPZ file (format: docs/outputs.md).

    Every array is stored as it is (bit for bit); a ``metadata`` entry holds JSON with the
    signal names, units, controller, scenario, window and task labels.
    """
    arrays = {k: getattr(result, k) for k in SIGNALS if getattr(result, k) is not None}
    meta = {"format": "smcarm.Result", "version": NPZ_FORMAT,
            "controller": result.controller, "scenario": result.scenario,
            "window": [float(w) for w in result.window],
            "task_labels": list(result.task_labels),
            "signals": {k: {"unit": SIGNALS[k][0], "meaning": SIGNALS[k][1],
                            "shape": list(v.shape)} for k, v in arrays.items()}}
    extra = _extra_metadata(result)
    if extra:
        meta["extra"] = extra
    buf = io.BytesIO()
    np.savez(buf, metadata=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    return write_bytes_atomic(Path(path), buf.getvalue())


def _extra_metadata(result: Result) -> dict:
    """JSON-safe scalar fields added to Result after format 1 (kept on a round trip)."""
    known = set(SIGNALS) | {"controller", "scenario", "window", "task_labels"}
    out = {}
    for f in dataclasses.fields(result):
        v = getattr(result, f.name)
        if f.name not in known and (v is None or isinstance(v, str | int | float | bool)):
            out[f.name] = v
    return out


#: Largest saved-result file :func:`load_result` reads [bytes], on disk and decompressed alike.
MAX_RESULT_BYTES = 1 << 31


def _npz_members(data: bytes, label: str, max_bytes: int) -> dict[str, tuple]:
    """Each ``.npy`` member's (dtype, shape) from its header, checked before any array is
    allocated: a header may claim any shape, and NumPy allocates what it claims."""
    out, total = {}, 0
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for info in zf.infolist():
            name = info.filename.removesuffix(".npy")
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                else:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            if dtype.hasobject:
                raise SmcarmError(f"{label}: array {name!r} holds Python objects; a saved "
                                  "result holds numbers and one JSON string")
            nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
            total += nbytes
            if total > max_bytes:
                raise SmcarmError(f"{label}: its arrays would take {total} bytes in memory, "
                                  f"over the limit of {max_bytes} bytes")
            out[name] = (dtype, shape)
    return out


def _meta_field(meta: dict, key: str, kind, label: str, default=None):
    """``meta[key]`` checked against ``kind`` (a type or a predicate)."""
    if key not in meta:
        if default is not None:
            return default
        raise SmcarmError(f"{label}: metadata has no {key!r}; not a saved smcarm result")
    v = meta[key]
    ok = kind(v) if callable(kind) and not isinstance(kind, type) else isinstance(v, kind)
    if not ok:
        raise SmcarmError(f"{label}: metadata {key!r} is {type(v).__name__} "
                          f"{json.dumps(v)[:60]}, not what a saved result holds")
    return v


def load_result(path, max_bytes: int = MAX_RESULT_BYTES) -> Result:
    """Read a file written by :func:`save_result` (:meth:`Result.save`); arrays come back bit
    for bit.

    Parameters
    ----------
    path : path-like
        The ``.npz`` file.
    max_bytes : int
        Largest file, and largest total of its decompressed arrays, accepted [bytes].

    Raises
    ------
    SmcarmError
        One line naming the file: not a regular file (a FIFO is refused, not waited on), over
        ``max_bytes`` on disk or once decompressed, not an NPZ, or not a saved smcarm result
        (metadata missing, of the wrong type or of another format version).
    """
    label = str(path)
    data = read_regular(path, max_bytes, "a saved result (NPZ)", SmcarmError)
    if not data:
        raise SmcarmError(f"{label}: empty file, not a saved smcarm result")
    try:
        members = _npz_members(data, label, max_bytes)
        if "metadata" not in members:
            raise SmcarmError(f"{label}: not a saved smcarm result (no metadata entry)")
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            raw = npz["metadata"]
            if raw.shape != () or raw.dtype.kind not in "US":
                raise SmcarmError(f"{label}: its metadata is not one JSON string")
            meta = json.loads(str(raw[()]))
            arrays = {k: npz[k] for k in SIGNALS if k in npz.files}
    except SmcarmError:
        raise
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise SmcarmError(f"{label}: not a saved smcarm result ({type(err).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != "smcarm.Result":
        raise SmcarmError(f"{label}: not a saved smcarm result (no smcarm metadata)")
    version = meta.get("version")
    if not isinstance(version, int) or version > NPZ_FORMAT:
        raise SmcarmError(f"{label}: saved result format {version!r}; this smcarm reads "
                          f"formats up to {NPZ_FORMAT}")

    def is_window(v):
        return (isinstance(v, list) and len(v) == 2
                and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v))

    def is_labels(v):
        return isinstance(v, list) and all(isinstance(x, str) for x in v)

    controller = _meta_field(meta, "controller", str, label)
    scenario = _meta_field(meta, "scenario", str, label)
    window = _meta_field(meta, "window", is_window, label)
    labels = _meta_field(meta, "task_labels", is_labels, label)
    extra_in = _meta_field(meta, "extra", dict, label, default={})
    for k in ("t", "q", "dq", "q_ref", "dq_ref", "tau"):
        if k not in arrays:
            raise SmcarmError(f"{label}: saved result has no {k!r} array")
    for k, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise SmcarmError(f"{label}: array {k!r} has dtype {a.dtype}, expected numbers")
    nt = arrays["t"].shape[0] if arrays["t"].ndim == 1 else -1
    for k, a in arrays.items():
        if nt < 0 or a.ndim == 0 or a.shape[0] != nt:
            raise SmcarmError(f"{label}: array {k!r} has shape {a.shape}; every signal has one "
                              f"row per time (t has shape {arrays['t'].shape})")
    fields = {f.name: f for f in dataclasses.fields(Result)}
    extra = {k: v for k, v in extra_in.items() if k in fields and k not in SIGNALS}
    for k, v in extra.items():
        want = type(fields[k].default)
        if (want is str and not isinstance(v, str)) or not (
                v is None or isinstance(v, str | int | float | bool)):
            raise SmcarmError(f"{label}: metadata 'extra.{k}' is {type(v).__name__}, "
                              f"expected {want.__name__}")
    return Result(**{k: arrays.get(k) for k in SIGNALS}, controller=controller,
                  scenario=scenario, window=tuple(float(w) for w in window),
                  task_labels=tuple(labels), **extra)


def plot_result(result: Result, path=None):
    """Overview figure of one run (errors, velocity errors, torques); saved as a PNG at
    ``path`` when given, returned either way."""
    from smcarm.outputs.figures import plot_comparison  # Matplotlib: only when drawing

    return plot_comparison([result], path=path)


RESULT_IO.update(save=save_result, plot=plot_result)
