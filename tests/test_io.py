"""Files: atomic writes, JSON/CSV/NPZ/figures, output folders (qcm_jax.files, .serialize,
.csv_writer), run metadata (qcm_jax.metadata), checkpoints (qcm_jax.checkpoints)."""

from __future__ import annotations

import ast
import csv
import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qcm_jax import files, metadata
from qcm_jax.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from qcm_jax.csv_writer import write_csv
from qcm_jax.files import (
    OutputError,
    OutputExistsError,
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    check_out_dir,
    prepare_out_dir,
    safe_join,
    save_figure,
)
from qcm_jax.metadata import run_meta
from qcm_jax.serialize import Records, json_text, load_npz_safe, write_json, write_npz

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


class Boom(RuntimeError):
    pass


def _strict_json(text):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


# ---- atomic writes ---------------------------------------------------------------------------


def test_failure_mid_write_leaves_nothing(tmp_path):
    target = tmp_path / "out.bin"

    def half_then_fail(handle):
        handle.write(b"half of the data")
        raise Boom("disk on fire")

    with pytest.raises(Boom):
        atomic_write(target, half_then_fail)
    assert list(tmp_path.iterdir()) == []


def test_failure_keeps_previous_file(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old\n")

    def fail(handle):
        handle.write("new, partial")
        raise Boom

    with pytest.raises(Boom):
        atomic_write(target, fail, binary=False)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_failure_in_rename_leaves_no_temp(tmp_path, monkeypatch):
    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", broken_replace)
    with pytest.raises(OSError):
        atomic_write_bytes(tmp_path / "x.bin", b"123")
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_contents_and_mode(tmp_path):
    atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01\xff")
    atomic_write_text(tmp_path / "t.txt", "a\r\nb é\n")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01\xff"
    assert (tmp_path / "t.txt").read_bytes() == "a\r\nb é\n".encode()
    umask = os.umask(0)
    os.umask(umask)
    # mkstemp makes 0600 files; outputs must get the usual permissions.
    assert stat.S_IMODE((tmp_path / "t.txt").stat().st_mode) == 0o666 & ~umask


def test_atomic_write_keeps_existing_mode(tmp_path):
    target = tmp_path / "run.sh"
    target.write_text("old")
    target.chmod(0o750)
    atomic_write_text(target, "new")
    assert stat.S_IMODE(target.stat().st_mode) == 0o750
    assert target.read_text() == "new"


def test_atomic_write_missing_folder(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        atomic_write_text(tmp_path / "nope" / "x.txt", "x")


# ---- JSON ------------------------------------------------------------------------------------


def test_write_json_numpy_and_nan(tmp_path):
    obj = {
        "a": np.float32(1.5),
        "b": np.int64(3),
        "c": np.array([[1.0, np.nan], [np.inf, -2.0]]),
        "d": float("nan"),
        "e": (np.bool_(True), Path("x/y"), None),
        7: "int key",
    }
    path = write_json(tmp_path / "m.json", obj)
    text = path.read_text()
    assert text.endswith("\n") and text.startswith("{\n  ")
    assert _strict_json(text) == {
        "a": 1.5,
        "b": 3,
        "c": [[1.0, None], [None, -2.0]],
        "d": None,
        "e": [True, "x/y", None],
        "7": "int key",
    }


def test_records_are_the_rows_json_writes(tmp_path):
    # A table written column by column reads back as the row dicts the json module writes
    # (every float to the same double: repr round-trips), one row a line; and one line.
    rng = np.random.default_rng(1)
    n = 500
    columns = {
        "x": rng.standard_normal(n).astype(np.float32) * 10.0 ** rng.integers(-30, 30, n),
        "y": np.where(rng.random(n) < 0.1, np.nan, rng.random(n)),
        "z": np.where(rng.random(n) < 0.05, -np.inf, 1.0),
        "seed": rng.integers(0, 2**40, n),
        "safe": rng.random(n) < 0.5,
        "comfort": rng.choice(np.array(["a little \"uncomfortable\"", "comfortable", "é"]), n),
    }

    def plain(v):
        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.floating):
            return float(v) if np.isfinite(v) else None
        return str(v)

    rows = [{k: plain(c[i]) for k, c in columns.items()} for i in range(n)]
    want = json.loads(json.dumps({"results": rows, "n": n}, allow_nan=False))
    text = write_json(tmp_path / "r.json", {"results": Records(columns), "n": n}).read_text()
    assert _strict_json(text) == want
    assert len(text.splitlines()) == n + 5  # {, "results": [, the rows, ], "n", }
    assert _strict_json(json_text({"results": Records(columns), "n": n}, one_line=True)) == want
    assert "\n" not in json_text({"results": Records(columns)}, one_line=True)


def test_plain_number_lists_and_empty_tables_convert_as_element_by_element():
    # The fast paths (lists of plain numbers, float columns through json's encoder) give what
    # the element-by-element conversion gives: non-finite values as null, bools and NumPy
    # scalars converted, an empty table empty.
    from qcm_jax.serialize import to_jsonable

    assert to_jsonable([1.0, 2, -0.0, 5e-324]) == [1.0, 2, -0.0, 5e-324]
    assert to_jsonable([1.0, float("nan"), 2, float("-inf")]) == [1.0, None, 2, None]
    assert to_jsonable([True, 1.5]) == [True, 1.5]
    assert to_jsonable([np.float32(0.1), 2.0]) == [float(np.float32(0.1)), 2.0]
    assert Records({"x": np.array([], np.float32)}).lines() == []
    assert Records({"x": np.array([np.nan, 0.1, -np.inf], np.float32)}).lines() == [
        '{"x": null}', '{"x": ' + repr(float(np.float32(0.1))) + "}", '{"x": null}']


def test_write_json_rejects_unknown_type_and_leaves_nothing(tmp_path):
    with pytest.raises(TypeError, match="object"):
        write_json(tmp_path / "m.json", {"x": object()})
    assert list(tmp_path.iterdir()) == []


# ---- CSV -------------------------------------------------------------------------------------


def test_write_csv_columns_readable_by_numpy_and_csv(tmp_path):
    rng = np.random.default_rng(0)
    fn = rng.uniform(1, 4, size=7)
    accel = rng.lognormal(size=7).astype(np.float32)
    seeds = np.arange(7)
    path = write_csv(tmp_path / "t.csv", {"fn_hz": fn, "accel_rms": accel, "seed": seeds})
    table = np.genfromtxt(path, delimiter=",", names=True)
    assert table.dtype.names == ("fn_hz", "accel_rms", "seed")
    np.testing.assert_allclose(table["fn_hz"], fn, rtol=1e-9)
    np.testing.assert_allclose(table["accel_rms"], accel, rtol=1e-6)
    np.testing.assert_array_equal(table["seed"], seeds)
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["fn_hz", "accel_rms", "seed"] and len(rows) == 8
    assert rows[1][2] == "0"


def test_write_csv_rows_with_strings_missing_and_nan(tmp_path):
    rows = [
        {"name": 'a, "quoted"', "x": 1.0},
        {"name": "b", "x": float("nan"), "flag": True},
        {"x": 0.1},
    ]
    path = write_csv(tmp_path / "r.csv", rows, float_format="%.3f")
    with open(path, newline="") as handle:
        read = list(csv.DictReader(handle))
    assert list(read[0]) == ["name", "x", "flag"]
    assert read[0] == {"name": 'a, "quoted"', "x": "1.000", "flag": ""}
    assert read[1] == {"name": "b", "x": "nan", "flag": "True"}
    assert read[2] == {"name": "", "x": "0.100", "flag": ""}


def test_write_csv_errors(tmp_path):
    with pytest.raises(ValueError, match="different lengths"):
        write_csv(tmp_path / "a.csv", {"a": [1, 2], "b": [1]})
    with pytest.raises(ValueError, match="1-D"):
        write_csv(tmp_path / "a.csv", {"a": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="dicts"):
        write_csv(tmp_path / "a.csv", [[1, 2]])
    assert list(tmp_path.iterdir()) == []


# ---- NPZ -------------------------------------------------------------------------------------


def test_write_npz_round_trip(tmp_path):
    arrays = {
        "x": np.linspace(0, 1, 5, dtype=np.float32),
        "n": np.arange(6).reshape(2, 3),
        "names": np.array(["a", "bc"]),
        "file": np.array(True),  # a name np.savez itself could not take
    }
    path = write_npz(tmp_path / "d.npz", **arrays)
    with np.load(path) as loaded:  # default allow_pickle=False
        assert sorted(loaded.files) == sorted(arrays)
        for name, arr in arrays.items():
            np.testing.assert_array_equal(loaded[name], arr)
            assert loaded[name].dtype == arr.dtype
    back = load_npz_safe(path)
    assert set(back) == set(arrays)


def test_write_npz_refuses_object_arrays(tmp_path):
    with pytest.raises(ValueError, match="dtype object"):
        write_npz(tmp_path / "o.npz", ok=np.zeros(2), bad=np.array([1, "a", None], dtype=object))
    assert list(tmp_path.iterdir()) == []


def test_load_npz_safe_refuses_pickles_and_bare_npy(tmp_path):
    pickled = tmp_path / "p.npz"
    pickled.write_bytes(b"\x80\x04K\x01.")  # a pickle stream, hand-written
    with pytest.raises(ValueError):
        load_npz_safe(pickled)
    bare = tmp_path / "a.npy"
    np.save(bare, np.arange(3))
    with pytest.raises(ValueError, match="not an .npz"):
        load_npz_safe(bare)


# ---- figures ---------------------------------------------------------------------------------


def test_save_figure(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    try:
        png = save_figure(fig, tmp_path / "f.png", dpi=50)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        pdf = save_figure(fig, tmp_path / "f.pdf")
        assert pdf.read_bytes()[:5] == b"%PDF-"
        with pytest.raises(ValueError, match="unknown figure format"):
            save_figure(fig, tmp_path / "f.nope")
        with pytest.raises(ValueError, match="unknown figure format"):
            save_figure(fig, tmp_path / "noext")
        assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf", "f.png"]
    finally:
        plt.close(fig)


@pytest.mark.parametrize("name", ["f.png", "f.pdf"])  # PNG: write_png; others: fig.savefig
def test_save_figure_failure_leaves_nothing(tmp_path, monkeypatch, name):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    fig = plt.figure()
    try:

        def fail(*args, **kwargs):
            args[1 if isinstance(args[0], Image.Image) else 0].write(b"\x89PNG partial")
            raise Boom

        monkeypatch.setattr(fig, "savefig", fail)
        monkeypatch.setattr(Image.Image, "save", fail)
        with pytest.raises(Boom):
            save_figure(fig, tmp_path / name)
        assert list(tmp_path.iterdir()) == []
    finally:
        plt.close(fig)


# ---- output folders --------------------------------------------------------------------------


def test_check_out_dir_creates_nothing(tmp_path):
    target = tmp_path / "a" / "b" / "c"
    assert check_out_dir(target) == target
    assert list(tmp_path.iterdir()) == []


def test_prepare_out_dir_creates_parents(tmp_path):
    target = tmp_path / "a" / "b"
    assert prepare_out_dir(target) == target
    assert target.is_dir() and list(target.iterdir()) == []  # the probe file is gone
    assert prepare_out_dir(target) == target  # empty: fine again


def test_non_empty_folder_needs_force(tmp_path):
    (tmp_path / "old.csv").write_text("x")
    for fn in (check_out_dir, prepare_out_dir):
        with pytest.raises(OutputExistsError) as info:
            fn(tmp_path)
        # The library names its parameters (the CLI says --out/--force: test_cli_bad_input).
        assert str(info.value) == (
            f"out = {tmp_path}: folder exists and is not empty (force=True overwrites it)"
        )
        assert fn(tmp_path, force=True) == tmp_path
    assert (tmp_path / "old.csv").read_text() == "x"  # force deletes nothing
    assert issubclass(OutputExistsError, ValueError) and issubclass(OutputError, ValueError)


def test_out_dir_is_a_file_or_under_a_file(tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    for fn in (check_out_dir, prepare_out_dir):
        with pytest.raises(OutputError, match="not a folder") as info:
            fn(a_file)
        assert not isinstance(info.value, OutputExistsError)
        with pytest.raises(OutputError, match=re.escape(f"{a_file} is not a folder")):
            fn(a_file / "sub" / "dir")
    assert [p.name for p in tmp_path.iterdir()] == ["f"]


@pytest.mark.skipif(IS_ROOT, reason="root can write into read-only folders")
def test_out_dir_not_writable(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        for fn in (check_out_dir, prepare_out_dir):
            with pytest.raises(OutputError, match="not writable"):
                fn(locked / "new")
            with pytest.raises(OutputError, match="not writable"):
                fn(locked)
    finally:
        locked.chmod(0o700)


def test_out_dir_not_writable_as_reported_by_access(tmp_path, monkeypatch):
    # The same checks as above, for runs as root (where the real permission test is skipped).
    (tmp_path / "existing").mkdir()
    monkeypatch.setattr(files.os, "access", lambda path, mode: False)
    with pytest.raises(OutputError, match=re.escape(f"{tmp_path} is not writable")):
        check_out_dir(tmp_path / "new" / "deeper")
    with pytest.raises(OutputError, match="folder is not writable"):
        check_out_dir(tmp_path / "existing")
    assert [p.name for p in tmp_path.iterdir()] == ["existing"]


def test_prepare_out_dir_probe_catches_what_access_misses(tmp_path, monkeypatch):
    def no_temp(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(files.tempfile, "TemporaryFile", no_temp)
    with pytest.raises(OutputError, match="not writable .*Read-only file system"):
        prepare_out_dir(tmp_path / "x")


# ---- safe_join -------------------------------------------------------------------------------


def test_safe_join_accepts_plain_and_nested_names(tmp_path):
    assert safe_join(tmp_path, "a.csv") == tmp_path / "a.csv"
    assert safe_join(tmp_path, "figs/a.png") == tmp_path / "figs" / "a.png"
    assert safe_join(str(tmp_path), Path("b.json")) == tmp_path / "b.json"


@pytest.mark.parametrize("name", ["", ".", "/etc/passwd", "../x", "a/../../x", "a/.."])
def test_safe_join_refuses_escapes(tmp_path, name):
    with pytest.raises(ValueError, match="file name"):
        safe_join(tmp_path, name)


def test_safe_join_refuses_symlink_escape(tmp_path):
    out = tmp_path / "out"
    outside = tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    (out / "link").symlink_to(outside)
    (out / "inner").mkdir()
    (out / "ok").symlink_to(out / "inner")
    with pytest.raises(ValueError, match="outside the output folder"):
        safe_join(out, "link/x.csv")
    assert safe_join(out, "ok/x.csv") == out / "ok" / "x.csv"


# ---- run_meta --------------------------------------------------------------------------------


def test_run_meta_is_json_and_complete():
    settings = {
        "simulation": {"speed": np.float64(30.0), "dt": float("nan")},
        "design": {"fn": np.array([1.0, 2.0])},
    }
    meta = run_meta(settings, kernel="scan", seeds=np.arange(3), command=["qcm-jax", "run"])
    text = json.dumps(meta, allow_nan=False)
    back = _strict_json(text)
    assert back["settings"] == {
        "simulation": {"speed": 30.0, "dt": None},
        "design": {"fn": [1.0, 2.0]},
    }
    assert back["seeds"] == [0, 1, 2]
    assert back["command"] == ["qcm-jax", "run"]
    assert back["qcm_jax_version"] not in ("", None)
    for name in ("python", "jax", "jaxlib", "numpy", "evosax", "matplotlib"):
        assert name in back["versions"]
    assert back["versions"]["numpy"] == np.__version__
    assert back["jax"]["backend"] == "cpu" or back["jax"]["backend"]
    assert isinstance(back["jax"]["devices"], list) and back["jax"]["devices"]
    assert isinstance(back["jax"]["x64"], bool)
    assert back["jax"]["kernel"] == "scan"  # what the caller said ran
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", back["timestamp_utc"])
    commit = back["git"]["commit"]
    assert commit is None or re.fullmatch(r"[0-9a-f]{40}", commit)
    assert back["git"]["dirty"] in (None, True, False)
    assert back["platform"]["cpu_count"] >= 1


def test_run_meta_default_command_is_argv(monkeypatch):
    monkeypatch.setattr(metadata.sys, "argv", ["prog", "--x", "1"])
    assert run_meta({})["command"] == ["prog", "--x", "1"]


def test_run_meta_survives_missing_git(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(metadata.subprocess, "run", no_git)
    assert run_meta({})["git"] == {"commit": None, "dirty": None}


def test_run_meta_records_the_kernel_it_is_told():
    assert run_meta({}, kernel="spectral")["jax"]["kernel"] == "spectral"
    assert run_meta({})["jax"]["kernel"] is None  # not told: not recorded, never guessed
    with pytest.raises(ValueError, match="kernel = 'lsim': expected one of native, scan"):
        run_meta({}, kernel="lsim")


FILE_MODULES = ("files", "serialize", "csv_writer", "metadata", "checkpoints")


def test_file_modules_do_not_import_the_kernels():
    # meta.json is told which kernel ran: importing qcm_jax.native may start a C++ build.
    root = Path(files.__file__).parent
    for name in FILE_MODULES:
        tree = ast.parse((root / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                named = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                named = [a.name for a in node.names]
            else:
                continue
            assert not any(n.startswith(("qcm_jax.native", "qcm_jax.simulate")) for n in named), (
                name, ast.unparse(node))


_NO_BUILD = r"""
import json, sys
from pathlib import Path
from qcm_jax import metadata, serialize
from qcm_jax.simulate import kernel_name
out = Path(sys.argv[1])
serialize.write_json(out / "meta.json", metadata.run_meta({}, kernel=kernel_name("spectral")))
from qcm_jax import cli, native
code = cli.main(["simulate", "--method", "spectral", "--fn", "1", "--xi", "0.3", "--length",
                 "20", "--out", str(out / "run"), "--quiet"])
print(json.dumps([code, native._library.cache_info().currsize, native._compiler_version
                  .cache_info().currsize]))
"""


def test_a_spectral_run_writes_its_meta_without_building_the_native_kernel(tmp_path):
    # A compiler that only leaves a trace, and an empty kernel cache: a build (or even the
    # compiler's --version, the first step of one) would show.
    trace = tmp_path / "compiler-was-run"
    fake = tmp_path / "fakecxx"
    fake.write_text(f"#!/bin/sh\ntouch {trace}\nexit 1\n")
    fake.chmod(0o755)
    cache = tmp_path / "native-cache"
    env = {**os.environ, "CXX": str(fake), "QCM_JAX_NATIVE_DIR": str(cache),
           "QCM_JAX_KERNEL": "auto", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", _NO_BUILD, str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    code, libraries, versions = json.loads(done.stdout.strip().splitlines()[-1])
    assert code == 0 and libraries == 0 and versions == 0
    assert not trace.exists() and not (cache.exists() and any(cache.iterdir()))
    for meta_file in (tmp_path / "meta.json", tmp_path / "run" / "meta.json"):
        assert json.loads(meta_file.read_text())["jax"]["kernel"] == "spectral"


def test_io_is_gone_every_caller_moved():
    # The split is finished: the old module does not exist, so nothing can import it by habit.
    import importlib.util

    assert importlib.util.find_spec("qcm_jax.io") is None


# ---- checkpoints -----------------------------------------------------------------------------


def _example_checkpoint(path):
    arrays = {
        "population": np.random.default_rng(1).uniform(size=(8, 2)),
        "fitness": np.arange(16, dtype=np.float32).reshape(8, 2),
        "rank": np.array([0, 1, 1, 2, 0, 3, 2, 1], dtype=np.int32),
        "mask": np.array([True, False, True]),
        "generation": np.array(17),
        "empty": np.zeros((0, 3)),
        "labels": np.array(["a", "bb"]),
        "big_endian": np.arange(3, dtype=">f8"),
    }
    meta = {"generation": 17, "key": [1, 2], "note": "é", "nan": float("nan")}
    save_checkpoint(path, arrays, meta)
    return arrays, meta


def _same(loaded, arrays):
    return set(loaded) == set(arrays) and all(
        loaded[k].dtype == arrays[k].dtype
        and loaded[k].shape == arrays[k].shape
        and loaded[k].tobytes() == arrays[k].tobytes()
        for k in arrays
    )


def test_checkpoint_round_trip(tmp_path):
    path = tmp_path / "ck.npz"
    arrays, meta = _example_checkpoint(path)
    loaded, loaded_meta = load_checkpoint(path)
    assert _same(loaded, arrays)
    assert loaded_meta == {**meta, "nan": None}
    assert list(tmp_path.iterdir()) == [path]


def test_checkpoint_missing(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        load_checkpoint(tmp_path / "none.npz")
    with pytest.raises(CheckpointError, match="is a folder"):
        load_checkpoint(tmp_path)


def _small_checkpoint(path):
    """Two arrays (float data, strings), their metadata and checksum: every byte of it is
    tried below (the dtypes are round-tripped above, with the larger example)."""
    arrays = {"population": np.random.default_rng(1).uniform(size=(8, 2)),
              "labels": np.array(["a", "bb"])}
    save_checkpoint(path, arrays, {"generation": 17, "note": "é"})
    return arrays


def test_checkpoint_every_truncation_detected(tmp_path):
    path = tmp_path / "ck.npz"
    _small_checkpoint(path)
    raw = path.read_bytes()
    bad = tmp_path / "bad.npz"
    for length in range(len(raw)):
        bad.write_bytes(raw[:length])
        with pytest.raises(CheckpointError) as info:
            load_checkpoint(bad)
        assert "\n" not in str(info.value) and str(bad) in str(info.value)


def test_checkpoint_every_byte_flip_detected_or_harmless(tmp_path):
    # Flipping a byte the zip format does not use for content (a timestamp, say) may leave a
    # readable file; then the content must be exactly the original. Anything else must raise.
    path = tmp_path / "ck.npz"
    arrays = _small_checkpoint(path)
    raw = path.read_bytes()
    data_offset = raw.index(np.random.default_rng(1).uniform(size=(8, 2)).tobytes())
    bad = tmp_path / "bad.npz"
    detected = 0
    for i in range(len(raw)):
        flipped = bytearray(raw)
        flipped[i] ^= 0x10
        bad.write_bytes(bytes(flipped))
        try:
            loaded, _meta = load_checkpoint(bad)
        except CheckpointError:
            detected += 1
            if data_offset <= i < data_offset + 128:
                continue
        else:
            assert not data_offset <= i < data_offset + 128, f"flip in array data at {i} missed"
            assert _same(loaded, arrays), f"flip at byte {i} loaded different data"
    assert detected > len(raw) // 2


def test_checkpoint_tampered_content_fails_checksum(tmp_path):
    path = tmp_path / "ck.npz"
    _example_checkpoint(path)
    members = load_npz_safe(path)
    members["generation"] = np.array(18)  # a valid archive, re-written with one value changed
    write_npz(path, **members)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(path)
    members = load_npz_safe(path)
    members["__meta__"] = np.frombuffer(b'{"generation": 99}', dtype=np.uint8)
    write_npz(path, **members)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(path)


def test_checkpoint_renamed_array_fails_checksum(tmp_path):
    path = tmp_path / "ck.npz"
    _example_checkpoint(path)
    members = load_npz_safe(path)
    members["fitness2"] = members.pop("fitness")
    write_npz(path, **members)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(path)


def test_checkpoint_not_a_checkpoint_or_pickle(tmp_path):
    plain = write_npz(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(CheckpointError, match="not a qcm_jax checkpoint"):
        load_checkpoint(plain)
    pickled = tmp_path / "p.npz"
    pickled.write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(pickled)


def test_checkpoint_refuses_reserved_names_and_objects(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "c.npz", {"__meta__": np.zeros(1)}, {})
    with pytest.raises(ValueError, match="dtype object"):
        save_checkpoint(tmp_path / "c.npz", {"x": np.array([{}], dtype=object)}, {})
    assert list(tmp_path.iterdir()) == []


def test_no_pickle_or_eval_in_sources():
    root = Path(files.__file__).parent
    for name in ("files.py", "serialize.py", "checkpoints.py", "config.py"):
        source = (root / name).read_text()
        assert "allow_pickle=True" not in source
        assert not re.search(r"^\s*(import|from)\s+pickle", source, re.MULTILINE)
        assert not re.search(r"(?<![.\w])eval\(", source)
