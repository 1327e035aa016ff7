"""Interrupted and repeated runs: ``optimize --resume`` and ``rerun``.

The reference is always a second, uninterrupted run of the same command: a run killed with
SIGKILL between two checkpoints and resumed must write the very same Pareto set (byte for byte),
a damaged checkpoint must be refused (never loaded), a resume with other settings must be
refused naming the difference, and ``qcm-jax rerun DIR`` must reproduce DIR's table exactly.
"""

from __future__ import annotations

import io as _io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from qcm_jax import cli
from qcm_jax.checkpoints import CheckpointError, load_checkpoint
from qcm_jax.metadata import project_version

from _runs import SMALL_PROBLEM

GENERATIONS = 200  # a few ms each; the run is frozen (SIGSTOP) to be read
# tests/_runs.py's optimize problem: the same compiled programs (generations and checkpoints
# change none), so that in the whole suite these processes read them from its compilation cache.
OPTIMIZE = [*SMALL_PROBLEM, "--generations", str(GENERATIONS), "--checkpoint-every", "2",
            "--no-figures"]
TIMEOUT_S = 120


def _qcm(*args: str) -> list[str]:
    return [sys.executable, "-m", "qcm_jax", *args]


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "QCM_JAX_DEVICES"}


def _checkpoint_generation(path: Path) -> int | None:
    """The generation saved in ``path``, or None while there is none (writes are atomic)."""
    if not path.exists():
        return None
    try:
        return int(load_checkpoint(path)[1]["generation"])
    except CheckpointError:  # replaced between exists() and open(): read it next time
        return None


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One optimize run killed mid-way (and a copy of it as killed), one run left to finish."""
    root = tmp_path_factory.mktemp("resume")
    killed, reference = root / "killed", root / "reference"
    victim = subprocess.Popen(_qcm(*OPTIMIZE, "--out", str(killed)), env=_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # The uninterrupted run goes at the same time (2 cores): it is the reference.
    ref = subprocess.Popen(_qcm(*OPTIMIZE, "--out", str(reference)), env=_env(),
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # Freeze the run (SIGSTOP) before reading its checkpoint, so that the generation read
        # is the one it is killed at; let it go on (SIGCONT) until that is at least 4.
        deadline = time.monotonic() + TIMEOUT_S
        generation = None
        while time.monotonic() < deadline and victim.poll() is None:
            if (killed / "checkpoint.npz").exists():
                victim.send_signal(signal.SIGSTOP)
                generation = _checkpoint_generation(killed / "checkpoint.npz")
                if generation is not None and generation >= 4:
                    break
                victim.send_signal(signal.SIGCONT)
            time.sleep(0.003)
        assert victim.poll() is None, (
            f"the run ended before it could be killed (last checkpoint {generation}); "
            f"raise GENERATIONS. stderr: {victim.stderr.read().decode()[-2000:]}")
        assert generation is not None and 4 <= generation < GENERATIONS, generation
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=30)
        killed_at = _checkpoint_generation(killed / "checkpoint.npz")
        assert killed_at == generation
        assert not (killed / "pareto.csv").exists(), "the killed run was not interrupted"
        shutil.copytree(killed, root / "killed_copy")
        _, ref_err = ref.communicate(timeout=TIMEOUT_S)
        assert ref.returncode == 0, ref_err.decode()[-2000:]
    finally:
        for proc in (victim, ref):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {"root": root, "killed": killed, "reference": reference,
            "killed_copy": root / "killed_copy", "killed_at": killed_at}


def test_killed_run_resumes_to_the_uninterrupted_result(runs, x64_off, capsys):
    # Resumed in this process, as the console script runs (x64 off: tests/test_float32_path.py
    # shows the two write the same bytes).
    assert cli.main(["optimize", "--resume", str(runs["killed"]), "--quiet"]) == 0, \
        capsys.readouterr().err
    for name in ("pareto.csv", "history.csv", "table5.csv"):
        resumed = (runs["killed"] / name).read_bytes()
        assert resumed == (runs["reference"] / name).read_bytes(), f"{name} differs"
    assert load_checkpoint(runs["killed"] / "checkpoint.npz")[1]["generation"] == GENERATIONS


def _files(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _truncate_half(raw: bytes) -> bytes:
    return raw[: len(raw) // 2]


def _flip_in(member: str, where: float):
    """Flip one bit of a member's stored bytes (not of zip bookkeeping such as mod times,
    which carry no content: a checkpoint differing there is still the same checkpoint)."""
    def damage(raw: bytes) -> bytes:
        with zipfile.ZipFile(_io.BytesIO(raw)) as archive:
            info = archive.getinfo(member)
        # local header: 30 bytes, then the name and the extra field, then the data
        name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26:
                                                       info.header_offset + 30])
        start = info.header_offset + 30 + name_len + extra_len
        i = start + min(int(info.compress_size * where), info.compress_size - 1)
        return raw[:i] + bytes([raw[i] ^ 0x01]) + raw[i + 1:]
    return damage


@pytest.mark.parametrize("damage", [
    pytest.param(_truncate_half, id="truncated-half"),
    pytest.param(lambda raw: raw[:-1], id="truncated-1-byte"),
    pytest.param(lambda raw: b"", id="empty"),
    pytest.param(_flip_in("x.npy", 0.99), id="flip-population"),
    pytest.param(_flip_in("x.npy", 0.0), id="flip-npy-header"),
    pytest.param(_flip_in("key.npy", 0.99), id="flip-prng-key"),
    pytest.param(_flip_in("__meta__.npy", 0.5), id="flip-meta"),
    pytest.param(_flip_in("__checksum__.npy", 0.99), id="flip-checksum"),
])
def test_corrupt_checkpoint_is_refused(runs, damage, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(runs["killed_copy"], folder)
    checkpoint = folder / "checkpoint.npz"
    raw = checkpoint.read_bytes()
    checkpoint.write_bytes(damage(raw))
    before = _files(folder)
    assert cli.main(["optimize", "--resume", str(folder), "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcm-jax: error: "), lines
    assert str(checkpoint) in lines[0] and "Traceback" not in err
    assert _files(folder) == before, "a refused resume must not write anything"


def test_resume_with_other_settings_is_refused(runs, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(runs["killed_copy"], folder)
    before = _files(folder)
    assert cli.main(["optimize", "--resume", str(folder), "--speed", "40", "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcm-jax: error: "), lines
    assert "speed" in lines[0] and "40" in lines[0] and "30" in lines[0], lines[0]
    assert _files(folder) == before


# ---------------------------------------------------------------------------------------------
# rerun
# ---------------------------------------------------------------------------------------------


def test_rerun_of_a_sweep_reproduces_its_table(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["sweep", "--out", "first", "--length", "30", "--fn", "0:3:4",
                     "--xi", "0.2,0.5", "--seeds", "2", "--seed", "7", "--no-figures",
                     "--quiet"]) == 0
    assert cli.main(["rerun", "first"]) == 0
    first = (tmp_path / "first" / "sweep.csv").read_bytes()
    assert (tmp_path / "first_rerun" / "sweep.csv").read_bytes() == first
    assert len(first.splitlines()) == 1 + 4 * 2  # header + fn × xi rows (seed statistics)


def test_rerun_of_a_simulation_reproduces_its_results(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["simulate", "--out", "first", "--length", "30", "--fn", "1", "2.5",
                     "--xi", "0.3", "--seeds", "3", "--speed", "25", "--quiet"]) == 0
    # Its own process, as a user would run it (no compilation or state shared).
    proc = subprocess.run(_qcm("rerun", "first", "--out", "again"), cwd=tmp_path, env=_env(),
                          capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    first = (tmp_path / "first" / "results.csv").read_bytes()
    assert (tmp_path / "again" / "results.csv").read_bytes() == first
    assert len(first.splitlines()) == 1 + 2 * 3  # header + designs × seeds
    # A second rerun into the same, now non-empty, folder needs --force.
    capsys.readouterr()
    assert cli.main(["rerun", "first", "--out", "again"]) == 2
    assert cli.main(["rerun", "first", "--out", "again", "--force"]) == 0
    assert (tmp_path / "again" / "results.csv").read_bytes() == first


# ---------------------------------------------------------------------------------------------
# resume across versions
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def other_version_run(runs, tmp_path_factory):
    """The finished reference run, its run.json saying another qcm-jax version made it."""
    folder = tmp_path_factory.mktemp("versions") / "run"
    shutil.copytree(runs["reference"], folder)
    run = json.loads((folder / "run.json").read_text())
    assert run["qcm_jax_version"] == project_version()  # the key the check reads
    run["qcm_jax_version"] = "0.0.1-older"
    (folder / "run.json").write_text(json.dumps(run))
    return folder


def test_resume_of_another_versions_run_is_refused(other_version_run, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(other_version_run, folder)
    before = _files(folder)
    assert cli.main(["optimize", "--resume", str(folder), "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcm-jax: error: "), lines
    assert "0.0.1-older" in lines[0] and project_version() in lines[0]
    assert "--allow-other-version" in lines[0]
    assert _files(folder) == before


def test_resume_of_another_versions_run_when_allowed(other_version_run, tmp_path, capsys,
                                                    x64_off):
    folder = tmp_path / "run"
    shutil.copytree(other_version_run, folder)
    assert cli.main(["optimize", "--resume", str(folder), "--allow-other-version",
                     "--quiet"]) == 0, capsys.readouterr().err
    assert json.loads((folder / "run.json").read_text())["qcm_jax_version"] == \
        project_version()  # the finished run records the version that finished it
