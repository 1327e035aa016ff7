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

__all__ = ["load_npz_safe", "to_jsonable", "write_json", "write_npz"]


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


def _json_key(key: Any) -> str:
    if isinstance(key, str):
        return key
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, (bool, int, float)) or key is None:
        return json.dumps(key)
    raise TypeError(f"cannot use {type(key).__name__} {key!r} as a JSON object key")


def write_json(path: PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON (indent 2, trailing newline) atomically; see :func:`to_jsonable`
    for the conversions. The output is strict JSON (no NaN/Infinity tokens)."""
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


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
