"""The path every CLI user runs: float32 with ``jax_enable_x64`` off (conftest turns it on for
the rest of the suite). Each check runs with x64 off and on (the ``x64`` fixture)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from qcm_jax import cli, nsga2, simulate
from qcm_jax.nsga2 import _problems as problems
from qcm_jax.simulate import Scenario

from _runs import SMALL_OPTIMIZE


@pytest.fixture(scope="module")
def fresh_process_metrics():
    """acc_rms and fdyn_rms bytes (hex) of a float32 simulation in a fresh process, where x64
    is off as for CLI users."""
    code = ("import numpy as np; from qcm_jax import simulate; from qcm_jax.simulate import "
            "Scenario; s = Scenario()._replace(road=Scenario().road._replace(length=30.0)); "
            "m = simulate(s, np.array([9870.0, 2.5e4]), np.array([623.0, 1.5e3]), [0, 1], "
            "dtype=np.float32); print(m.acc_rms.tobytes().hex(), m.fdyn_rms.tobytes().hex())")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=True)
    return done.stdout.split()


def test_float32_simulation_does_not_depend_on_x64(x64, fresh_process_metrics):
    scenario = Scenario()._replace(road=Scenario().road._replace(length=30.0))
    got = simulate(scenario, np.array([9870.0, 2.5e4]), np.array([623.0, 1.5e3]), [0, 1],
                   dtype=np.float32)
    assert got.acc_rms.dtype == np.float32
    acc, fdyn = fresh_process_metrics
    assert np.asarray(got.acc_rms).tobytes().hex() == acc
    assert np.asarray(got.fdyn_rms).tobytes().hex() == fdyn


def test_nsga2_float32_is_deterministic_and_sane(x64):
    # tests/test_nsga2.py's small ZDT1 run (30 variables, pop 20, 30 generations): with x64 on
    # the program it compiles is this one.
    lower, upper = problems.zdt_bounds(30)
    runs = [nsga2.minimize(problems.zdt1, lower, upper, pop_size=20, n_generations=30,
                           ref_point=[1.1, 1.1], seed=3) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    x, f = np.asarray(runs[0].x), np.asarray(runs[0].f)
    assert x.dtype == np.float32 and ((x >= 0) & (x <= 1)).all()
    g = 1 + 9 * x[:, 1:].astype(np.float64).mean(axis=1)  # ZDT1 in numpy
    np.testing.assert_allclose(f, np.stack([x[:, 0], g * (1 - np.sqrt(x[:, 0] / g))], -1),
                               rtol=1e-4, atol=1e-5)
    # it went somewhere: at a random start g ≈ 1 + 9 · 0.5 (29 uniforms), so f2 ≳ 4 at f1 = 0
    assert f[:, 1].min() < 1.5 and len(f) >= 5


def test_optimize_in_process_is_what_the_console_script_writes(tmp_path, x64_off):
    """With x64 off the suite's in-process CLI is byte for byte the user's console script
    (with it on, NSGA-II draws another random stream, documented in the README; the rest of
    the suite runs optimize that way). The script runs second: it reads the programs the
    in-process runs put in the suite's compilation cache."""
    inside, script = tmp_path / "inside", tmp_path / "script"
    assert cli.main([*SMALL_OPTIMIZE, "--no-figures", "--out", str(inside)]) == 0
    subprocess.run([sys.executable, "-m", "qcm_jax", *SMALL_OPTIMIZE, "--no-figures", "--out",
                    str(script)], check=True, timeout=300, capture_output=True)
    assert (inside / "pareto.csv").read_bytes() == (script / "pareto.csv").read_bytes()
