"""``csv_writer.write_csv`` formats a column at a time; its bytes must be those of the plain
writer it replaced: ``csv.writer`` fed one row at a time, each cell formatted on its own."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from qcm_jax import csv_writer


def _reference_cell(value, float_format: str) -> str:
    if isinstance(value, np.generic):
        value = value.item()
    if value is None:
        return ""
    if isinstance(value, (bool, int)):
        return str(value)
    if isinstance(value, float):
        return float_format % value
    return str(value)


def _reference_csv(path, header, rows, float_format="%.10g") -> None:
    with open(path, "w", encoding="utf-8", newline="") as handle:
        out = csv.writer(handle, lineterminator="\n")
        out.writerow(header)
        for row in rows:
            out.writerow([_reference_cell(v, float_format) for v in row])


def _reference_columns(path, columns, float_format="%.10g") -> None:
    cols = [np.asarray(v).tolist() for v in columns.values()]
    _reference_csv(path, [str(k) for k in columns], [list(r) for r in zip(*cols)], float_format)


_WORDS = ["ok", "", "a,b", 'say "hi"', "line\nbreak", "cr\rhere", " lead", "nul\0", "é ü",
          "nan", "-0", ",", '"', "True"]


def _random_columns(rng, n: int) -> dict:
    floats = rng.standard_normal(n) * 10.0 ** rng.integers(-30, 30, n)
    special = rng.integers(0, 8, n)
    floats[special == 0] = np.nan
    floats[special == 1] = np.inf
    floats[special == 2] = -np.inf
    floats[special == 3] = -0.0
    floats[special == 4] = 0.0
    runs = np.repeat(rng.choice([0.0, -0.0, np.nan, 1.5, 1e300], n // 7 + 1), 7)[:n]
    return {
        "f64": floats,
        "f32": floats.astype(np.float32),
        "f16": rng.standard_normal(n).astype(np.float16),
        "runs": runs,
        "const": np.full(n, 2.0),
        "same": floats.copy(),  # equal to another column: formatted once, written twice
        "i64": rng.integers(-(2**62), 2**62, n),
        "u8": rng.integers(0, 255, n).astype(np.uint8),
        "i_runs": np.repeat(np.arange(n // 10 + 1), 10)[:n],
        "bool": rng.random(n) < 0.5,
        "text": rng.choice(_WORDS, n),
        "text_runs": np.repeat(rng.choice(_WORDS, n // 9 + 1), 9)[:n],
        "obj": np.array([None if i % 3 == 0 else (i if i % 3 == 1 else 0.1 * i)
                         for i in range(n)], dtype=object),
        "c128": rng.standard_normal(n) + 1j,
        'odd "name", too': np.arange(n),
    }


@pytest.mark.parametrize("n", [0, 1, 5, 63, 64, 200, 1001])
@pytest.mark.parametrize("float_format", ["%.10g", "%.17g", "%.3f", "%e", "%s", "%.2f,x"])
def test_columns_byte_identical_to_row_writer(tmp_path, monkeypatch, n, float_format):
    monkeypatch.setattr(csv_writer, "_CSV_BLOCK_ROWS", 97)  # several blocks, some runs cut across
    columns = _random_columns(np.random.default_rng(n), n)
    csv_writer.write_csv(tmp_path / "new.csv", columns, float_format=float_format)
    _reference_columns(tmp_path / "ref.csv", columns, float_format)
    assert (tmp_path / "new.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()


@pytest.mark.parametrize("values", [["", "a", ""], [np.nan, -0.0], [1, 2], []])
def test_single_column_byte_identical(tmp_path, values):
    # The csv module writes a row of one empty cell as '""'.
    for name in ("x", ""):
        csv_writer.write_csv(tmp_path / "new.csv", {name: np.asarray(values)})
        _reference_columns(tmp_path / "ref.csv", {name: np.asarray(values)})
        assert (tmp_path / "new.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()


def test_rows_byte_identical(tmp_path, monkeypatch):
    monkeypatch.setattr(csv_writer, "_CSV_BLOCK_ROWS", 3)
    rows = [{"a": 1.5, "b": "x,y"}, {"b": None, "c": np.float32(0.1)}, {"a": np.nan},
            {"c": True, "a": np.int64(7)}, {}, {"d": 'q"', "a": -0.0}, {"a": float("inf")}]
    csv_writer.write_csv(tmp_path / "new.csv", rows)
    header = []
    for row in rows:
        header += [k for k in row if k not in header]
    _reference_csv(tmp_path / "ref.csv", header, [[r.get(h) for h in header] for r in rows])
    assert (tmp_path / "new.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()


@pytest.mark.parametrize("rows", [[], [{}], [{}, {}, {}]])
def test_rows_without_cells(tmp_path, rows):
    csv_writer.write_csv(tmp_path / "new.csv", rows)
    _reference_csv(tmp_path / "ref.csv", [], [[] for _ in rows])
    assert (tmp_path / "new.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()


def test_no_columns(tmp_path):
    csv_writer.write_csv(tmp_path / "new.csv", {})
    _reference_csv(tmp_path / "ref.csv", [], [])
    assert (tmp_path / "new.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()


@pytest.mark.parametrize("float_format", ["%.10g", "%g", "%.3E", "%.2f", "%+.4g", "%.17g"])
def test_periodic_columns_byte_identical(tmp_path, float_format):
    # An inner axis repeated over the outer ones (a sweep's ξ): few values, no runs; each
    # distinct value is formatted once. A column whose start repeats and whose rest does not
    # must come out as well.
    rng = np.random.default_rng(3)
    base = rng.standard_normal(37) * 10.0 ** rng.integers(-8, 8, 37)
    base[:4] = [np.nan, -0.0, 0.0, np.inf]
    n = 5000
    late = np.tile(base, n // 37 + 1)[:n]
    late[2000:] = rng.standard_normal(n - 2000)
    columns = {"f64": np.tile(base, n // 37 + 1)[:n],
               "f32": np.tile(base.astype(np.float32), n // 37 + 1)[:n],
               "int": np.tile(np.arange(-3, 4), n // 7 + 1)[:n],
               "text": np.tile(np.array(_WORDS), n // len(_WORDS) + 1)[:n],
               "late": late}
    csv_writer.write_csv(tmp_path / "new.csv", columns, float_format=float_format)
    _reference_columns(tmp_path / "ref.csv", columns, float_format)
    assert (tmp_path / "new.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()

