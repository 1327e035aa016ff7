"""Many devices and many processes give exactly the single-device numbers.

Device counts are fixed when JAX starts, so each configuration runs in its own subprocess with
``QCM_JAX_DEVICES=N`` and writes its outputs; the test compares them bit for bit.
"""

import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from qcm_jax.serialize import load_npz_safe

ENV = {k: v for k, v in os.environ.items() if not k.startswith("XLA_")}


def _start_sweep(out, devices):
    cmd = [sys.executable, "-m", "qcm_jax", "sweep", "--fn", "0:6:7", "--xi", "0.2,0.5",
           "--seeds", "3", "--no-figures", "--quiet", "--out", str(out)]
    env = {**ENV, "QCM_JAX_DEVICES": str(devices)}
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    # The three configurations at once: each process mostly waits on its own (single-threaded)
    # XLA compilation, so together they take little more than the slowest.
    tmp = tmp_path_factory.mktemp("dist")
    outs = {n: tmp / f"d{n}" for n in (1, 2, 3)}
    procs = {n: _start_sweep(out, n) for n, out in outs.items()}
    try:
        errors = {n: p.communicate(timeout=240)[1] for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    for n, p in procs.items():
        assert p.returncode == 0, errors[n]
    return outs


@pytest.mark.parametrize("devices", [2, 3])
def test_sweep_same_on_1_2_3_devices(sweeps, devices):
    one = load_npz_safe(sweeps[1] / "sweep.npz")
    many = load_npz_safe(sweeps[devices] / "sweep.npz")
    for name in ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max", "liftoff_fraction", "status"):
        np.testing.assert_array_equal(one[name], many[name], err_msg=name)
    assert (sweeps[1] / "sweep.csv").read_bytes() == (sweeps[devices] / "sweep.csv").read_bytes()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_gather_the_single_process_sweep(sweeps, tmp_path):
    port = _free_port()
    out = tmp_path / "mp"
    base = [sys.executable, "-m", "qcm_jax", "sweep", "--fn", "0:6:7", "--xi", "0.2,0.5",
            "--seeds", "3", "--no-figures", "--quiet", "--out", str(out),
            "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    env = {**ENV, "QCM_JAX_DEVICES": "1"}
    procs = [subprocess.Popen([*base, "--process-id", str(i)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    try:
        results = [p.communicate(timeout=240) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, err) in zip(procs, results):
        assert p.returncode == 0, err
    one = load_npz_safe(sweeps[1] / "sweep.npz")
    two = load_npz_safe(out / "sweep.npz")
    for name in ("acc_rms", "fdyn_rms", "fdyn_max", "status"):
        np.testing.assert_array_equal(one[name], two[name], err_msg=name)


def test_unreachable_coordinator_fails_fast_with_one_line(tmp_path):
    cmd = [sys.executable, "-m", "qcm_jax", "simulate", "--coordinator", "no.such.host.invalid:1",
           "--num-processes", "2", "--process-id", "1"]
    proc = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "coordinator" in proc.stderr
