"""Checkpoints: arrays and a JSON header in one ``.npz``, checksummed (SHA-256) together.

A checkpoint is written atomically (:func:`qcm_jax.files.atomic_write`) without pickle; loading
verifies the checksum, so a truncated, corrupt or edited file is refused with
:class:`CheckpointError` (one line) rather than resumed from. Used by ``optimize`` (one file per
generation) and ``sweep`` (one file per finished block).
"""

from __future__ import annotations

import hashlib
import io as _io
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qcm_jax.files import PathLike, atomic_write
from qcm_jax.serialize import _check_plain_arrays, _write_npz_members, load_npz_safe, to_jsonable

__all__ = ["CheckpointError", "load_checkpoint", "save_checkpoint"]


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated, corrupt or was modified after it was written."""


_META_KEY = "__meta__"
_CHECKSUM_KEY = "__checksum__"
_CHECKSUM_DOMAIN = b"qcm_jax checkpoint v1\0"


def _checksum(arrays: Mapping[str, np.ndarray], meta_bytes: bytes) -> bytes:
    digest = hashlib.sha256(_CHECKSUM_DOMAIN)

    def feed(chunk: bytes) -> None:
        # Length-prefixed so that no two different inputs concatenate to the same stream.
        digest.update(len(chunk).to_bytes(8, "little"))
        digest.update(chunk)

    for name in sorted(arrays):
        arr = arrays[name]
        feed(name.encode("utf-8"))
        feed(repr(np.lib.format.dtype_to_descr(arr.dtype)).encode("utf-8"))
        feed(repr(tuple(int(n) for n in arr.shape)).encode("ascii"))
        feed(np.ascontiguousarray(arr).tobytes())
    feed(meta_bytes)
    return digest.digest()


def save_checkpoint(path: PathLike, arrays: Mapping[str, Any], meta: Mapping[str, Any]) -> Path:
    """Write a checkpoint atomically: the arrays, a JSON-encoded ``meta`` and a SHA-256 checksum
    over both, as an ``.npz`` without pickles.

    Args:
        path: destination file (conventionally ``*.npz``).
        arrays: ``{name: array}``; names must not start with ``__`` (reserved).
        meta: JSON-able dict (see :func:`to_jsonable`; NaN is stored as ``None``).

    Raises:
        ValueError: a reserved or empty name, or an object array.
    """
    for name in arrays:
        if isinstance(name, str) and name.startswith("__"):
            raise ValueError(f"save_checkpoint: array name {name!r} is reserved (starts with '__')")
    checked = _check_plain_arrays(arrays, "save_checkpoint")
    meta_bytes = json.dumps(to_jsonable(dict(meta)), sort_keys=True, allow_nan=False).encode()
    members = dict(checked)
    members[_META_KEY] = np.frombuffer(meta_bytes, dtype=np.uint8)
    members[_CHECKSUM_KEY] = np.frombuffer(_checksum(checked, meta_bytes), dtype=np.uint8)
    return atomic_write(path, lambda f: _write_npz_members(f, members), binary=True)


def load_checkpoint(path: PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Load a checkpoint written by :func:`save_checkpoint` and verify its checksum.

    Returns:
        ``(arrays, meta)``.

    Raises:
        CheckpointError: the file is missing, unreadable, truncated, corrupt, not a checkpoint,
            or its content does not match its checksum.
    """
    where = os.fspath(path)
    if not os.path.exists(where):
        raise CheckpointError(f"{where}: no such checkpoint file")
    if os.path.isdir(where):
        raise CheckpointError(f"{where}: is a folder, not a checkpoint file")
    try:
        # Read the whole file first so that every later failure is about its content.
        with open(where, "rb") as handle:
            raw = handle.read()
    except OSError as exc:
        raise CheckpointError(f"{where}: cannot read checkpoint ({exc.strerror or exc})") from exc
    try:
        members = load_npz_safe(_io.BytesIO(raw))
    except Exception as exc:
        # Any failure to parse (bad zip, bad CRC, bad .npy header, short read) means the bytes
        # on disk are not what was written; report it as one kind of error.
        reason = str(exc).splitlines()[0] if str(exc) else ""
        raise CheckpointError(
            f"{where}: truncated or corrupt checkpoint ({type(exc).__name__}: {reason})"
        ) from exc
    if _META_KEY not in members or _CHECKSUM_KEY not in members:
        raise CheckpointError(f"{where}: not a qcm_jax checkpoint (no {_META_KEY}/{_CHECKSUM_KEY})")
    meta_arr = members.pop(_META_KEY)
    stored = members.pop(_CHECKSUM_KEY)
    if meta_arr.dtype != np.uint8 or meta_arr.ndim != 1 or stored.dtype != np.uint8:
        raise CheckpointError(
            f"{where}: corrupt checkpoint (bad {_META_KEY}/{_CHECKSUM_KEY} dtype)"
        )
    meta_bytes = meta_arr.tobytes()
    if stored.tobytes() != _checksum(members, meta_bytes):
        raise CheckpointError(
            f"{where}: checkpoint checksum mismatch (the file was modified or corrupted)"
        )
    try:
        meta = json.loads(meta_bytes.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:  # pragma: no cover - checksummed
        raise CheckpointError(f"{where}: corrupt checkpoint metadata ({exc})") from exc
    return members, meta
