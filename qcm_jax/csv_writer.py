"""CSV tables, written atomically (:func:`qcm_jax.files.atomic_write`).

:func:`write_csv` takes ``{name: column}`` or a list of row dicts. Cells are formatted a
column (and a block of rows) at a time, runs of equal values once; the bytes are those of a
``csv.writer`` fed one row at a time (tests/test_csv_writer.py compares them).
"""

from __future__ import annotations

import csv
import io as _io
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from qcm_jax.files import PathLike, atomic_write

__all__ = ["write_csv"]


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
_UNIQUE_PROBE = 1024  # a column's first cells, to guess whether it has few distinct values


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
    """The cells of a 1-D column, formatting each run of equal values once (or each distinct
    value once, for a column of few values that do not come in runs)."""
    kind, size = arr.dtype.kind, arr.dtype.itemsize
    if arr.size < 64 or not (kind in "iubU" or (kind == "f" and size <= 8)):
        return _csv_format_array(arr, float_format)
    # Runs of bitwise-equal values (0.0 and -0.0 differ, as their cells do); sweep tables hold
    # long runs (an axis repeated over the others, a constant column).
    bits = arr if kind == "U" else arr.view(f"u{size}")
    starts = np.flatnonzero(np.concatenate(([True], bits[1:] != bits[:-1])))
    if len(starts) <= arr.size // 4:
        texts = np.asarray(_csv_format_array(arr[starts], float_format), dtype=object)
        return np.repeat(texts, np.diff(np.append(starts, arr.size))).tolist()
    # An inner axis repeated over the outer ones (the sweep's ξ): few distinct values, no runs.
    if np.unique(bits[:_UNIQUE_PROBE]).size <= _UNIQUE_PROBE // 4:
        _, first, inverse = np.unique(bits, return_index=True, return_inverse=True)
        if first.size <= arr.size // 4:
            texts = np.asarray(_csv_format_array(arr[first], float_format), dtype=object)
            return texts[inverse].tolist()
    return _csv_format_array(arr, float_format)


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
