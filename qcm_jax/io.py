"""Files: atomic writes, output folders, run metadata and checkpoints.

This module knows nothing physical. Every writer goes through :func:`atomic_write`: the bytes
land in a temporary file in the destination folder, are flushed and fsynced, and only then
``os.replace`` puts the file under its final name. A crash or an exception therefore leaves
either the old file or the new one, never half of one, and no temporary file behind.

Nothing here uses pickle: NumPy files are written with ``allow_pickle=False`` and read back the
same way, and object arrays are refused.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import io as _io
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "CheckpointError",
    "OutputError",
    "OutputExistsError",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_out_dir",
    "load_checkpoint",
    "load_npz_safe",
    "prepare_out_dir",
    "run_meta",
    "safe_join",
    "save_checkpoint",
    "save_figure",
    "to_jsonable",
    "write_csv",
    "write_json",
    "write_npz",
]

PathLike = str | os.PathLike


class OutputError(ValueError):
    """An output folder or file cannot be used (not creatable, not writable, not a folder)."""


class OutputExistsError(OutputError):
    """The output folder exists and is not empty, and overwriting was not allowed."""


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated, corrupt or was modified after it was written."""


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------


def _default_file_mode() -> int:
    # mkstemp creates files 0600; final outputs should get the usual 0666 & ~umask. Reading the
    # umask with os.umask() would briefly change it for every thread, so read it from /proc.
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o644


def _fsync_dir(folder: Path) -> None:
    # Makes the rename itself durable on POSIX; not possible (nor needed) on every platform.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(
    path: PathLike,
    writer: Callable[[IO[Any]], object],
    *,
    binary: bool = True,
    suffix: str | None = None,
    encoding: str = "utf-8",
) -> Path:
    """Call ``writer(file)`` on a temporary file next to ``path``, then rename it to ``path``.

    Args:
        path: final file name; its folder must exist.
        writer: writes the content into the open file object it is given.
        binary: open the temporary file in binary (``"wb"``) or text (``"w"``) mode.
        suffix: temporary file suffix; defaults to the suffix of ``path`` (some writers, such
            as matplotlib, look at it).
        encoding: text encoding when ``binary`` is False.

    Returns:
        ``Path(path)``.

    If ``writer`` (or the flush, fsync or rename) raises, the temporary file is removed and the
    exception propagates; nothing appears under ``path`` and an existing file there is untouched.
    """
    final = Path(path)
    folder = final.parent if str(final.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"{final}: cannot write, folder {folder} does not exist")
    suffix = final.suffix if suffix is None else suffix
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{final.name}.", suffix=suffix + ".tmp")
    tmp = Path(tmp_name)
    try:
        mode = final.stat().st_mode & 0o7777 if final.exists() else _default_file_mode()
        if hasattr(os, "fchmod"):
            os.fchmod(fd, mode)
        if binary:
            handle = os.fdopen(fd, "wb")
        else:
            handle = os.fdopen(fd, "w", encoding=encoding, newline="")
        fd = -1  # owned by handle from here on
        with handle:
            writer(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, final)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(folder)
    return final


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(data), binary=True)


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; newlines are written as given (no translation)."""
    return atomic_write(path, lambda f: f.write(text), binary=False, encoding=encoding)


# --------------------------------------------------------------------------------------------
# JSON, CSV, NPZ, figures
# --------------------------------------------------------------------------------------------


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


def _csv_cell(value: Any, float_format: str) -> str:
    if isinstance(value, np.generic):
        value = value.item()
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return float_format % value
    return str(value)


# A float format whose output is only digits, signs, '.', 'e'/'E', 'nan' or 'inf': its cells
# never need quoting.
_PLAIN_FLOAT_FORMAT = re.compile(r"%[-+ #0]*\d*(?:\.\d*)?[eEfFgG]\Z")
# Characters after which the csv module may quote a cell (a superset of what it quotes for:
# the delimiter, the quote character, the line terminator); such cells go through it.
_CSV_SPECIAL = (",", '"', "\r", "\n", "\0")
_CSV_BLOCK_ROWS = 1 << 16  # rows formatted at a time: bounds the memory of the text


def _csv_format_array(arr: np.ndarray, float_format: str) -> list[str]:
    """``[_csv_cell(v, float_format) for v in arr.tolist()]``, one column at a time."""
    kind = arr.dtype.kind
    if kind == "f" and arr.dtype.itemsize <= 8:  # tolist() gives Python floats
        return list(map(float_format.__mod__, arr.tolist()))
    if kind in "iub":  # Python ints and bools: str()
        return list(map(str, arr.tolist()))
    if kind == "U":
        return arr.tolist()
    return [_csv_cell(v, float_format) for v in arr.tolist()]


def _csv_column_cells(arr: np.ndarray, float_format: str) -> list[str]:
    """The cells of a 1-D column, formatting each run of equal values once."""
    kind, size = arr.dtype.kind, arr.dtype.itemsize
    if arr.size < 64 or not (kind in "iubU" or (kind == "f" and size <= 8)):
        return _csv_format_array(arr, float_format)
    # Runs of bitwise-equal values (0.0 and -0.0 differ, as their cells do); sweep tables hold
    # long runs (an axis repeated over the others, a constant column).
    bits = arr if kind == "U" else arr.view(f"u{size}")
    starts = np.flatnonzero(np.concatenate(([True], bits[1:] != bits[:-1])))
    if len(starts) > arr.size // 4:
        return _csv_format_array(arr, float_format)
    texts = np.asarray(_csv_format_array(arr[starts], float_format), dtype=object)
    return np.repeat(texts, np.diff(np.append(starts, arr.size))).tolist()


def _csv_quote(cell: str) -> str:
    buffer = _io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow([cell, ""])
    return buffer.getvalue()[:-2]  # without the second (empty) cell's "," and the "\n"


def _csv_quoted(cells: list[str], lone: bool) -> list[str]:
    """``cells`` as the csv module writes them (quoted where needed); ``lone``: each row has
    this one cell only, where the csv module writes an empty cell as ``""``."""
    joined = "".join(cells)
    if any(ch in joined for ch in _CSV_SPECIAL):
        cache: dict[str, str] = {}
        quoted = []
        for cell in cells:
            if any(ch in cell for ch in _CSV_SPECIAL):
                if cell not in cache:
                    cache[cell] = _csv_quote(cell)
                cell = cache[cell]
            quoted.append(cell)
        cells = quoted
    if lone and "" in cells:
        cells = ['""' if c == "" else c for c in cells]
    return cells


def write_csv(
    path: PathLike,
    columns: Mapping[str, Any] | Iterable[Mapping[str, Any]],
    float_format: str = "%.10g",
) -> Path:
    """Write a table as CSV atomically: one header row, then one row per entry.

    Args:
        path: destination file.
        columns: either ``{name: 1-D array-like}`` with all columns of equal length, or a list of
            row dicts (the header is the union of their keys in first-seen order; a missing value
            is written as an empty cell).
        float_format: ``%``-format for floating-point cells; NaN is written as ``nan``.

    Strings are allowed and quoted by the csv module's rules where needed. Cells are formatted
    a column (and a block of rows) at a time; the bytes are those of a ``csv.writer`` fed one
    row at a time (tested against one).
    """
    if isinstance(columns, Mapping):
        header = [str(k) for k in columns]
        arrays = []
        for name, values in columns.items():
            arr = np.asarray(values)
            if arr.ndim != 1:
                raise ValueError(
                    f"write_csv: column {name!r} has shape {arr.shape}; expected a 1-D array"
                )
            arrays.append(arr)
        lengths = {len(a) for a in arrays}
        if len(lengths) > 1:
            sizes = ", ".join(f"{h}={len(a)}" for h, a in zip(header, arrays))
            raise ValueError(f"write_csv: columns have different lengths ({sizes})")
        n_rows = lengths.pop() if arrays else 0
        plain_floats = _PLAIN_FLOAT_FORMAT.match(float_format) is not None
        # Columns whose cells are digits, signs, '.', 'e', 'nan', 'inf', 'True', 'False' only.
        plain = [a.dtype.kind in "iub" or (plain_floats and a.dtype.kind == "f"
                                           and a.dtype.itemsize <= 8) for a in arrays]

        def block(start: int, stop: int) -> list[list[str]]:
            done: dict[tuple, list[str]] = {}  # equal columns (one seed: mean = p05 = ...)
            cells = []
            for arr, is_plain in zip(arrays, plain):
                part = arr[start:stop]
                key = (part.dtype.str, part.tobytes()) if part.dtype.kind in "fiubU" else None
                if key is None or key not in done:
                    column = _csv_column_cells(part, float_format)
                    column = column if is_plain else _csv_quoted(column, False)
                    if key is not None:
                        done[key] = column
                else:
                    column = done[key]
                cells.append(column)
            return cells
    else:
        records = list(columns)
        header = []
        for rec in records:
            if not isinstance(rec, Mapping):
                raise ValueError(
                    f"write_csv: rows must be dicts, got {type(rec).__name__}; "
                    "pass {name: column} or a list of {name: value}"
                )
            for key in rec:
                if str(key) not in header:
                    header.append(str(key))
        by_name = [{str(k): v for k, v in rec.items()} for rec in records]
        n_rows = len(records)

        def block(start: int, stop: int) -> list[list[str]]:
            return [_csv_quoted([_csv_cell(rec.get(h), float_format)
                                 for rec in by_name[start:stop]], False) for h in header]

    lone = len(header) == 1

    def _write(handle: IO[str]) -> None:
        handle.write(",".join(_csv_quoted(header, lone)) + "\n")
        for start in range(0, n_rows, _CSV_BLOCK_ROWS):
            stop = min(start + _CSV_BLOCK_ROWS, n_rows)
            if not header:  # rows without cells: empty lines, as the csv module writes them
                handle.write("\n" * (stop - start))
                continue
            cells = block(start, stop)
            if lone:  # a row of one empty cell is written '""'
                cells = [['""' if c == "" else c for c in cells[0]]]
            handle.write("\n".join(map(",".join, zip(*cells))) + "\n")

    return atomic_write(path, _write, binary=False)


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


def save_figure(fig: Any, path: PathLike, dpi: int = 150, **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure atomically; the format comes from the extension of ``path``.

    Raises:
        ValueError: ``path`` has no extension, or matplotlib cannot write that format.
    """
    final = Path(path)
    fmt = final.suffix[1:].lower()
    supported = fig.canvas.get_supported_filetypes()
    if fmt not in supported:
        allowed = ", ".join(sorted(supported))
        raise ValueError(
            f"save_figure: {final}: unknown figure format {fmt!r}; use one of {allowed}"
        )
    return atomic_write(
        final, lambda f: fig.savefig(f, format=fmt, dpi=dpi, **savefig_kwargs), binary=True
    )


# --------------------------------------------------------------------------------------------
# Output folders
# --------------------------------------------------------------------------------------------


def check_out_dir(path: PathLike, *, force: bool = False) -> Path:
    """Check that ``path`` can be used as an output folder, creating nothing.

    Passes when ``path`` is an empty writable folder, a non-empty writable folder and ``force``
    is True, or does not exist and its nearest existing ancestor is a writable folder. Use it to
    validate every argument before computing anything; :func:`prepare_out_dir` then creates it.

    Returns:
        ``Path(path)`` with ``~`` expanded.

    Raises:
        OutputExistsError: the folder exists, is not empty, and ``force`` is False.
        OutputError: the path, or an ancestor, is not a folder, or it is not writable.
    """
    out = Path(path).expanduser()
    if out.exists():
        if not out.is_dir():
            raise OutputError(f"--out {out}: exists and is not a folder")
        if not os.access(out, os.W_OK | os.X_OK):
            raise OutputError(f"--out {out}: folder is not writable")
        if not force and any(out.iterdir()):
            raise OutputExistsError(
                f"--out {out}: folder exists and is not empty (use --force to overwrite)"
            )
        return out
    ancestor = out.absolute().parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"--out {out}: cannot create it, {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"--out {out}: cannot create it, {ancestor} is not writable")
    return out


def prepare_out_dir(path: PathLike, *, force: bool = False) -> Path:
    """Create the output folder ``path`` (and its parents) after :func:`check_out_dir`'s checks.

    With ``force`` an existing non-empty folder is accepted as is: nothing is deleted, files
    written later replace those of the same name.

    Returns:
        ``Path(path)`` with ``~`` expanded.

    Raises:
        OutputExistsError: the folder exists, is not empty, and ``force`` is False.
        OutputError: it cannot be created or a probe file cannot be written into it.
    """
    out = check_out_dir(path, force=force)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create folder ({exc.strerror or exc})") from exc
    try:
        # os.access can be wrong (network file systems, read-only mounts, root); a real file
        # cannot.
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise OutputError(f"--out {out}: folder is not writable ({exc.strerror or exc})") from exc
    return out


def safe_join(out_dir: PathLike, name: PathLike) -> Path:
    """``out_dir / name``, refusing any ``name`` that would land outside ``out_dir``.

    Raises:
        ValueError: ``name`` is empty, absolute, contains ``..``, or resolves (through a
            symbolic link) to a place outside ``out_dir``.
    """
    rel = Path(name)
    if not str(name) or rel == Path("."):
        raise ValueError(f"file name {str(name)!r}: must not be empty")
    if rel.is_absolute() or rel.anchor:
        raise ValueError(f"file name {str(name)!r}: must be relative to the output folder")
    if ".." in rel.parts:
        raise ValueError(f"file name {str(name)!r}: must not contain '..'")
    base = Path(out_dir)
    joined = base / rel
    base_real = base.resolve()
    joined_real = joined.resolve()
    if joined_real != base_real and base_real not in joined_real.parents:
        raise ValueError(
            f"file name {str(name)!r}: resolves to {joined_real}, outside the output folder "
            f"{base_real}"
        )
    return joined


# --------------------------------------------------------------------------------------------
# Run metadata
# --------------------------------------------------------------------------------------------


def _dist_version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _project_version() -> str:
    version = _dist_version("qcm-jax")
    if version:
        return version
    try:
        import qcm_jax

        return str(getattr(qcm_jax, "__version__", "unknown"))
    except ImportError:
        return "unknown"


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _git_state() -> dict[str, Any]:
    source_root = Path(__file__).resolve().parent.parent
    top = _git(["rev-parse", "--show-toplevel"], source_root)
    # An installed copy in site-packages may sit inside some unrelated repository; only report
    # a commit when the repository is the one holding this source tree.
    if top is None or Path(top).resolve() != source_root:
        return {"commit": None, "dirty": None}
    commit = _git(["rev-parse", "HEAD"], source_root)
    # --no-optional-locks: reading the status must not rewrite the index of the user's checkout.
    status = _git(["--no-optional-locks", "status", "--porcelain"], source_root)
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def _jax_state() -> dict[str, Any]:
    try:
        import jax

        from qcm_jax import native

        return {
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "x64": bool(jax.config.read("jax_enable_x64")),
            "kernel": native.resolve(None),  # time domain: native or scan (same numbers)
        }
    except Exception as exc:  # noqa: BLE001 - a broken accelerator setup must not stop the run
        return {
            "backend": None,
            "devices": [],
            "x64": None,
            "error": f"{type(exc).__name__}: {exc}",
        }


def run_meta(
    settings: Mapping[str, Any],
    *,
    seeds: Any = None,
    command: list[str] | str | None = None,
) -> dict[str, Any]:
    """Everything needed to reproduce a run, as a JSON-serializable dict.

    Args:
        settings: the full effective settings (for example the merged scenario).
        seeds: the seeds used (any JSON-able value, arrays included).
        command: the command line; defaults to ``sys.argv``.

    Returns:
        a dict with keys ``qcm_jax_version``, ``git`` (``commit``, ``dirty``; ``None`` when the
        source is not a git checkout), ``versions`` (python, jax, jaxlib, numpy, evosax,
        matplotlib, scipy), ``jax`` (``backend``, ``devices``, ``x64``, ``kernel``), ``platform``,
        ``timestamp_utc`` (ISO 8601), ``settings``, ``seeds`` and ``command``.
    """
    versions = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "numpy", "evosax", "matplotlib", "scipy"):
        versions[dist] = _dist_version(dist)
    meta = {
        "qcm_jax_version": _project_version(),
        "git": _git_state(),
        "versions": versions,
        "jax": _jax_state(),
        "platform": {
            "system": platform.platform(),
            "machine": platform.machine(),
            "processor": platform.processor() or None,
            "cpu_count": os.cpu_count(),
            "python_implementation": platform.python_implementation(),
        },
        "timestamp_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "settings": settings,
        "seeds": seeds,
        "command": list(sys.argv) if command is None else command,
    }
    return to_jsonable(meta)


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------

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
