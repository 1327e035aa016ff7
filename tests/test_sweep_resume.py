"""Interrupted sweeps: ``sweep --resume DIR`` after a kill.

The reference is an uninterrupted run of the same command (with the default blocks, so the
blocking is checked too): a sweep killed with SIGKILL between two blocks, or interrupted while
writing its outputs, and resumed must write the very same sweep.csv and sweep.npz, byte for
byte. A damaged checkpoint, other settings or another version are refused in one line (exit 2)
and nothing is written.
"""

from __future__ import annotations

import io as _io
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _one_line import assert_refused

from qcm_jax import checkpoints, cli, serialize, sweep
from qcm_jax.simulate import Scenario

SWEEP = ["sweep", "--length", "100", "--fn", "0.5:4:40", "--xi", "0.1:0.9:8", "--seeds", "4",
         "--no-figures", "--quiet"]
BLOCK = "16"  # 80 blocks of 16 simulations: a few ms each, so the run can be caught mid-way
TIMEOUT_S = 120


def _qcm(*args: str) -> list[str]:
    return [sys.executable, "-m", "qcm_jax", *args]


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "QCM_JAX_DEVICES"}


def _blocks(folder: Path) -> list[Path]:
    try:  # the folder vanishes when the sweep finishes (a finished sweep keeps no checkpoint)
        return sorted((folder / sweep.CHECKPOINT_DIR).glob("block_*.npz"))
    except FileNotFoundError:
        return []


def _files(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _caught_mid_way(folder: Path) -> bool:
    """Run the sweep into ``folder``, freeze it once 3 blocks are on disk and kill it; False
    if it finished (or failed) before that."""
    victim = subprocess.Popen(_qcm(*SWEEP, "--checkpoint-every", BLOCK, "--out", str(folder)),
                              env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline and victim.poll() is None:
            if len(_blocks(folder)) >= 3:
                victim.send_signal(signal.SIGSTOP)  # frozen: what is on disk is what is killed
                break
            time.sleep(0.002)
        if victim.poll() is not None:
            err = victim.stderr.read().decode()
            assert victim.returncode == 0, f"the sweep failed: {err[-2000:]}"
            return False
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=30)
        return True
    finally:
        if victim.poll() is None:
            victim.kill()
            victim.wait()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One sweep killed mid-way (and a copy of it as killed), one run left to finish."""
    root = tmp_path_factory.mktemp("sweep_resume")
    killed, reference = root / "killed", root / "reference"
    # The uninterrupted run first, in this process: it compiles the programs every resume
    # below runs (and puts them in the suite's cache, where the victim may find them).
    assert cli.main([*SWEEP, "--out", str(reference)]) == 0
    # Caught mid-way by polling: on a loaded machine the poller can sleep through the whole
    # run, so a sweep that finished first is run again (a fresh folder), at most 3 times.
    for attempt in range(3):
        folder = root / f"victim{attempt}"
        if _caught_mid_way(folder):
            folder.rename(killed)
            break
    else:
        pytest.fail("the sweep ended before it could be killed, 3 times; use smaller blocks")
    assert 3 <= len(_blocks(killed)) < 80 and not (killed / "sweep.csv").exists()
    shutil.copytree(killed, root / "killed_copy")
    return {"killed": killed, "reference": reference, "killed_copy": root / "killed_copy"}


def _copy(runs, tmp_path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(runs["killed_copy"], folder)
    return folder


def _same_outputs(folder: Path, reference: Path) -> None:
    for name in ("sweep.csv", "sweep.npz"):
        assert (folder / name).read_bytes() == (reference / name).read_bytes(), f"{name} differs"


def test_killed_sweep_resumes_to_the_uninterrupted_result(runs):
    # A kill mid-write leaves atomic_write's temporary file: the resume removes it.
    (runs["killed"] / sweep.CHECKPOINT_DIR / ".block_000999.npz.abc123.npz.tmp").write_bytes(b"x")
    assert cli.main(["sweep", "--resume", str(runs["killed"])]) == 0
    _same_outputs(runs["killed"], runs["reference"])
    assert not (runs["killed"] / sweep.CHECKPOINT_DIR).exists(), "a finished sweep keeps none"
    assert (runs["killed"] / "meta.json").exists()
    assert not any(p.name.endswith(".tmp") for p in runs["killed"].rglob("*"))


def test_resume_with_the_same_flags_given_again(runs, tmp_path):
    folder = _copy(runs, tmp_path)
    assert cli.main([*SWEEP, "--resume", str(folder)]) == 0
    _same_outputs(folder, runs["reference"])


def test_interrupted_while_writing_the_outputs(runs, tmp_path, monkeypatch):
    folder = _copy(runs, tmp_path)

    def killed_here(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(serialize, "write_npz", killed_here)
    assert cli.main(["sweep", "--resume", str(folder), "--quiet"]) == 130
    assert (folder / "sweep.csv").exists() and not (folder / "sweep.npz").exists()
    assert len(_blocks(folder)) == 80  # every block is saved before any output is written
    monkeypatch.undo()
    assert cli.main(["sweep", "--resume", str(folder), "--quiet"]) == 0
    _same_outputs(folder, runs["reference"])


def _refused(argv, folder: Path, capsys, *words) -> None:
    before = _files(folder)
    assert_refused(argv, capsys, *words)
    assert _files(folder) == before, "a refused resume must not write anything"


def _flip_last_member_byte(raw: bytes) -> bytes:
    with zipfile.ZipFile(_io.BytesIO(raw)) as archive:
        info = archive.infolist()[0]
    i = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size - 1
    return raw[:i] + bytes([raw[i] ^ 1]) + raw[i + 1:]


@pytest.mark.parametrize("which", ["header", "block"])
@pytest.mark.parametrize("damage", [lambda raw: raw[: len(raw) // 2], lambda raw: b"",
                                    _flip_last_member_byte],
                         ids=["truncated", "empty", "bit-flip"])
def test_corrupt_checkpoint_is_refused(runs, tmp_path, capsys, which, damage):
    folder = _copy(runs, tmp_path)
    path = (folder / sweep.CHECKPOINT_DIR / "sweep.npz" if which == "header"
            else _blocks(folder)[1])
    path.write_bytes(damage(path.read_bytes()))
    _refused(["sweep", "--resume", str(folder)], folder, capsys, str(path))


def test_resume_with_other_settings_is_refused(runs, tmp_path, capsys):
    folder = _copy(runs, tmp_path)
    _refused(["sweep", "--resume", str(folder), "--speed", "40"], folder, capsys,
             "sweep.speed = [40.0]")
    _refused(["sweep", "--resume", str(folder), "--seeds", "5"], folder, capsys, "seeds")
    _refused(["sweep", "--resume", str(folder), "--checkpoint-every", "17"], folder, capsys,
             "--checkpoint-every", "16")
    _refused(["sweep", "--resume", str(folder), "--out", str(tmp_path / "elsewhere")], folder,
             capsys, "--resume")


def test_resume_of_another_version_is_refused(runs, tmp_path, capsys):
    folder = _copy(runs, tmp_path)
    header = folder / sweep.CHECKPOINT_DIR / "sweep.npz"
    arrays, meta = checkpoints.load_checkpoint(header)
    # a valid checksum, another version
    checkpoints.save_checkpoint(header, arrays, {**meta, "qcm_jax_version": "0.0.1"})
    _refused(["sweep", "--resume", str(folder)], folder, capsys, "made by qcm-jax 0.0.1")


def test_block_of_another_sweep_is_refused(runs, tmp_path, capsys):
    folder = _copy(runs, tmp_path)
    block = _blocks(folder)[0]
    arrays, meta = checkpoints.load_checkpoint(block)
    checkpoints.save_checkpoint(block, arrays, {**meta, "fingerprint": "0" * 64})
    _refused(["sweep", "--resume", str(folder)], folder, capsys, str(block), "not a block")


def test_nothing_to_resume(runs, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(["sweep", "--resume", str(empty)], empty, capsys, "no sweep checkpoint")
    _refused(["sweep", "--resume", str(runs["reference"])], runs["reference"], capsys,
             "finished")


# ---------------------------------------------------------------------------------------------
# The library: blocks, and a failure at every block boundary
# ---------------------------------------------------------------------------------------------

SCENARIO = Scenario()._replace(road=Scenario().road._replace(length=20.0))
# Two cells of one road length (one compiled shape for every block size below: simulate pads
# batches to 16 designs and 2 roads).
GRID = dict(fn_hz=np.linspace(0.5, 4, 5), xi=np.array([0.2, 0.6]), seeds=np.arange(2),
            road_ks=[2.0, 3.0])


def _equal(a: sweep.SweepResult, b: sweep.SweepResult) -> None:
    assert np.array_equal(a.status, b.status)
    for m in sweep.METRICS:
        assert a.values[m].tobytes() == b.values[m].tobytes(), m


def test_plan_blocks_covers_the_grid_once():
    for n_cells, n_designs, n_seeds, size in [(1, 10, 3, 4), (2, 7, 5, 1), (3, 1, 9, 4),
                                              (1, 5, 5, 1000)]:
        count = np.zeros((n_cells, n_seeds, n_designs), int)
        for c, d0, d1, s0, s1 in sweep.plan_blocks(n_cells, n_designs, n_seeds, size):
            assert 1 <= (d1 - d0) * (s1 - s0) <= max(size, 1)
            count[c, s0:s1, d0:d1] += 1
        assert (count == 1).all()
    with pytest.raises(ValueError, match="block_size"):
        sweep.plan_blocks(1, 1, 1, 0)


def test_result_does_not_depend_on_the_blocks():
    whole = sweep.run_sweep(SCENARIO, **GRID)
    for size in (1, 3, 7):
        _equal(sweep.run_sweep(SCENARIO, **GRID, block_size=size), whole)


def test_failure_at_every_block_boundary_resumes_exactly(tmp_path, monkeypatch):
    whole = sweep.run_sweep(SCENARIO, **GRID)
    n_blocks = len(sweep.plan_blocks(2, 10, 2, 7))
    real = sweep.simulate
    for stop_at in range(n_blocks):
        folder = tmp_path / f"stop{stop_at}"
        calls = []

        def failing(*args, **kwargs):
            if len(calls) == stop_at:
                raise KeyboardInterrupt
            calls.append(1)
            return real(*args, **kwargs)

        monkeypatch.setattr(sweep, "simulate", failing)
        with pytest.raises(KeyboardInterrupt):
            sweep.run_sweep(SCENARIO, **GRID, checkpoint=folder, block_size=7)
        monkeypatch.setattr(sweep, "simulate", real)
        assert len(list(folder.glob("block_*.npz"))) == stop_at
        _equal(sweep.run_sweep(SCENARIO, **GRID, checkpoint=folder, block_size=7, resume=True),
               whole)


def test_fresh_run_drops_the_blocks_of_an_earlier_one(tmp_path):
    folder = tmp_path / "ck"
    sweep.run_sweep(SCENARIO, **{**GRID, "seeds": np.arange(5, 7)}, checkpoint=folder,
                    block_size=7)
    result = sweep.run_sweep(SCENARIO, **GRID, checkpoint=folder, block_size=7)
    _equal(result, sweep.run_sweep(SCENARIO, **GRID))
    _equal(sweep.run_sweep(SCENARIO, **GRID, checkpoint=folder, block_size=7, resume=True),
           result)
    with pytest.raises(checkpoints.CheckpointError, match="another sweep"):
        sweep.run_sweep(SCENARIO, **GRID, checkpoint=folder, block_size=4, resume=True)
