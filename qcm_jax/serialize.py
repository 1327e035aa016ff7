"""Plain data files without pickle: JSON documents and NumPy ``.npz`` archives.

NumPy files are written with ``allow_pickle=False`` and read back the same way, and object
arrays are refused; JSON is strict (NaN and ±inf are written as ``null``). Every file is
written atomically (:func:`qcm_jax.files.atomic_write`).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from qcm_jax.files import PathLike, atomic_write, atomic_write_text

__all__ = ["Records", "json_text", "load_npz_safe", "to_jsonable", "write_json", "write_npz"]


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` into plain JSON types: NumPy/JAX scalars and arrays become numbers and
    (nested) lists, tuples become lists, paths become strings, and NaN/±inf become ``None``
    (JSON has no NaN; ``null`` is what other tools read back)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {_json_key(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        if _plain_numbers(obj):
            return list(obj)
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        arr = np.asarray(obj)
        if arr.dtype.hasobject:
            return to_jsonable(arr.tolist())
        if np.iscomplexobj(arr):
            raise TypeError(f"cannot write complex array of shape {arr.shape} as JSON")
        return to_jsonable(arr.tolist())
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj, key=repr)]
    raise TypeError(f"cannot write {type(obj).__name__} value {obj!r} as JSON")


def _plain_numbers(items) -> bool:
    """Every item a finite float or an int (not a bool): JSON as it is. A C-speed test, so a
    list of 10⁵ design values is not converted one by one."""
    kinds = set(map(type, items))
    return kinds <= {float, int} and (float not in kinds or all(map(math.isfinite, items)))


def _json_key(key: Any) -> str:
    if isinstance(key, str):
        return key
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, (bool, int, float)) or key is None:
        return json.dumps(key)
    raise TypeError(f"cannot use {type(key).__name__} {key!r} as a JSON object key")


class Records:
    """A table to write as a JSON list of row objects, ``[{name: value, ...}, ...]``.

    Args:
        columns: ``{name: (n,) array}``, every column as long; floats (NaN and ±inf become
            ``null``), integers, booleans or strings.

    Formatted column by column (a float as Python writes it, which reads back to the same
    double), so a table of 10⁵ rows takes a fraction of a second instead of the ~10 s that
    row dicts through :mod:`json` took.
    """

    def __init__(self, columns: Mapping[str, Any]):
        self.columns = {name: np.asarray(values) for name, values in columns.items()}
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"Records: columns of different lengths {sorted(lengths)}")

    def lines(self) -> list[str]:
        """One JSON object per row."""
        cells = []
        for name, values in self.columns.items():
            key = json.dumps(str(name)) + ": "  # once a column, not once a cell
            cells.append([key + token for token in _tokens(values)])
        return ["{" + ", ".join(row) + "}" for row in zip(*cells)]


def _tokens(values: np.ndarray) -> list[str]:
    """The JSON token of each value of a 1-D column."""
    if values.dtype == np.bool_:
        return ["true" if v else "false" for v in values.tolist()]
    if np.issubdtype(values.dtype, np.integer):
        return [str(v) for v in values.tolist()]
    if np.issubdtype(values.dtype, np.floating):
        finite = np.isfinite(values)
        # repr of each double, by json's C encoder (the same text; no float repr holds ", ")
        tokens = json.dumps(values.astype(np.float64).tolist())[1:-1].split(", ")
        for i in np.flatnonzero(~finite):
            tokens[i] = "null"
        return tokens if values.size else []
    if values.dtype.kind in "US":
        text = values.astype(str)
        unique, inverse = np.unique(text, return_inverse=True)
        quoted = [json.dumps(str(u)) for u in unique.tolist()]
        return [quoted[i] for i in inverse.ravel().tolist()]
    raise TypeError(f"Records: cannot write a column of dtype {values.dtype} as JSON")


def _layout(obj: Any, indent: str | None) -> str:
    """JSON text of a :func:`to_jsonable` value (with :class:`Records` inside): containers of
    containers indented by two spaces, a container of scalars on one line, records one row a
    line; ``indent`` None: all on one line. Encoded by :mod:`json`'s C encoder, which
    ``json.dumps(indent=...)`` would bypass."""
    def block(open_, items, close):
        if not items:
            return open_ + close
        if indent is None:
            return open_ + ", ".join(items) + close
        inner = indent + "  "
        return open_ + "\n" + ",\n".join(inner + item for item in items) + "\n" + indent + close

    deeper = None if indent is None else indent + "  "
    if isinstance(obj, Records):
        return block("[", obj.lines(), "]")
    if isinstance(obj, dict) and any(isinstance(v, (dict, list, Records)) for v in obj.values()):
        return block("{", [f"{json.dumps(k)}: {_layout(v, deeper)}" for k, v in obj.items()], "}")
    if isinstance(obj, list) and any(isinstance(v, (dict, list, Records)) for v in obj):
        return block("[", [_layout(v, deeper) for v in obj], "]")
    return json.dumps(obj, allow_nan=False)


def json_text(obj: Any, *, one_line: bool = False) -> str:
    """``obj`` as strict JSON text laid out as :func:`write_json` writes it (``one_line``: all
    on one line), without a trailing newline."""
    return _layout(_with_records(obj), None if one_line else "")


def _with_records(obj: Any) -> Any:
    """:func:`to_jsonable`, leaving :class:`Records` as they are."""
    if isinstance(obj, Records):
        return obj
    if isinstance(obj, Mapping):
        return {_json_key(k): _with_records(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        if _plain_numbers(obj):
            return list(obj)
        return [_with_records(v) for v in obj]
    return to_jsonable(obj)


def write_json(path: PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON (trailing newline) atomically; see :func:`to_jsonable` for the
    conversions and :class:`Records` for tables. The output is strict JSON (no NaN/Infinity
    tokens): nested containers indented by two spaces, a list or object of plain values on one
    line, a table one row a line."""
    return atomic_write_text(path, json_text(obj) + "\n")


def _check_plain_arrays(arrays: Mapping[str, Any], what: str) -> dict[str, np.ndarray]:
    checked = {}
    for name, value in arrays.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{what}: array name {name!r} must be a non-empty string")
        arr = np.asarray(value)
        if arr.dtype.hasobject:
            raise ValueError(
                f"{what}: array {name!r} has dtype object; only numeric, bool and fixed-width "
                "string arrays can be saved (object arrays would need pickle)"
            )
        checked[name] = arr
    return checked


def _write_npz_members(handle: IO[bytes], arrays: Mapping[str, np.ndarray]) -> None:
    # The same layout as np.savez (one .npy per member, stored), written without pickle and
    # without np.savez's reserved keyword names, so any array name is allowed. Members carry a
    # fixed time stamp (zip's earliest), so the same arrays always give the same bytes.
    with zipfile.ZipFile(handle, mode="w", compression=zipfile.ZIP_STORED) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o600 << 16  # what ZipFile.open gives a member it names
            with zf.open(info, mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(arr), allow_pickle=False)


def write_npz(path: PathLike, **arrays: Any) -> Path:
    """Write arrays to an ``.npz`` file atomically; ``np.load(path)`` reads it back.

    Raises:
        ValueError: an array has dtype object (it would need pickle).
    """
    checked = _check_plain_arrays(arrays, "write_npz")
    return atomic_write(path, lambda f: _write_npz_members(f, checked), binary=True)


def load_npz_safe(path: PathLike) -> dict[str, np.ndarray]:
    """Load every array of an ``.npz`` file into a dict, with ``allow_pickle=False``.

    Raises:
        ValueError: the file is not an ``.npz`` archive (for example a bare ``.npy``) or needs
            pickle.
    """
    loaded = np.load(path, allow_pickle=False)
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an .npz archive (got a single array)")
    with loaded:
        return {name: loaded[name] for name in loaded.files}
