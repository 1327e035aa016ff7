"""Inputs valid one by one whose sizes are impossible together (qcm_jax.limits).

Each must be refused before anything is allocated or written: one line on stderr naming the
quantity, its value and the limit, exit status 2, no traceback, no output folder. Without the
checks these ended in an ``OverflowError`` (int32 step counts), a numpy ``_ArrayMemoryError``
or minutes of work before either.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from _one_line import assert_refused

from qcm_jax import cli, limits
from qcm_jax.road import RoadSpec
from qcm_jax.simulate import Scenario

INT32 = "2,147,483,647"
DESIGNS_1E10 = ["--fn", "1:2:100000", "--xi", "0.1:0.9:100000"]

CASES = [
    # command line, words the one line must hold
    (["simulate", "--length", "1e12"], ["road samples", "33,333,333,333,333", INT32]),
    (["simulate", "--dt", "1e-9"], ["road samples", "8,333,333,333", INT32]),
    (["simulate", "--dt", "1e-300"], ["road samples", "8.33e+300", INT32]),
    (["simulate", "--speed", "1e-6"], ["road samples", "250,000,000,000"]),
    (["simulate", "--length", "1e8"], ["road samples", "3,333,333,333"]),
    (["simulate", "--n-max", "1e12", "--length", "1e4", "--dt", "1e-12"],
     ["road samples"]),
    (["simulate", "--transient", "discard", "--settle-time", "3600", "--dt", "1e-6",
      "--length", "10"], ["lead-in steps", "3,600,000,000", INT32]),
    (["simulate", "--transient", "discard", "--settle-time", "1000", "--dt", "1e-6",
      "--length", "150", "--speed", "0.1"], ["time steps per simulation", INT32]),
    (["simulate", "--seeds", "1e9"], ["results of 1,000,000,000 simulations", "GiB"]),
    (["simulate", "--seeds", "1e12"], ["last road seed", "4,294,967,295"]),
    (["simulate", "--seed", "4294967290", "--seeds", "10"], ["last road seed", "4,294,967,299"]),
    (["simulate", *DESIGNS_1E10], ["simulations", "10,000,000,000", INT32]),
    (["simulate", "--fn", "1:2:100000", "--xi", "0.1:0.9:1000"],
     ["a table of 100,000,000 rows", "GiB"]),
    (["simulate", "--ks", "1:2:100000", "--bs", "1:2:100000"], ["simulations", INT32]),
    (["sweep", "--seeds", "1e9", "--fn", "1", "--xi", "0.2"],
     ["per-seed results of 1,000,000,000 simulations", "GiB"]),
    (["sweep", *DESIGNS_1E10], ["per-seed results of 10,000,000,000 simulations"]),
    (["sweep", "--speed", "1e-6", "30", "--fn", "1", "--xi", "0.2"],
     ["road samples", "speed 1e-06 m/s"]),
    (["sweep", "--seeds", "1e12"], ["last road seed"]),
    (["road", "--length", "1e12"], ["road samples", INT32]),
    (["road", "--seeds", "1e6", "--length", "1e5"], ["road table cells", INT32]),
    (["road", "--seeds", "150", "--length", "1e5", "--road-k", "2", "3"],
     ["road table of 300 roads", "needs 22.5 GiB", "16.0 GiB"]),
    (["road", "--seeds", "1e12"], ["last road seed"]),
    (["wheel-load", "--length", "1e12", "--plot", "w.png"], ["road samples", INT32]),
    (["wheel-load", "--fn", "1:2:100000", "--xi", "0.1:0.9:100000", "--plot", "w.png"],
     ["one design", "10,000,000,000"]),
    (["response", *DESIGNS_1E10, "--plot", "r.png"],
     ["frequency responses of 10,000,000,000 designs", "GiB"]),
    (["optimize", "--pop", "1e12"], ["population size", "1,000,000,000,000", "1,073,741,823"]),
    (["optimize", "--generations", "1e12", "--no-grid"],
     ["generations", "1,000,000,000,000", INT32]),
    (["optimize", "--seeds", "1e7", "--no-grid"], ["simulations", "GiB"]),
    (["optimize", "--length", "1e8"], ["road samples", INT32]),
    (["optimize", "--seeds", "30000", "--length", "1e5", "--no-grid"],
     ["road samples of all seeds", INT32]),
    (["reproduce", "--seeds", "1e9"], ["simulations", INT32]),
    (["config", "--pop", "1e12"], ["population size", "1,000,000,000,000"]),
    (["config", "--dt", "1e-9"], ["road samples", INT32]),
    (["simulate", "--method", "spectral", "--length", "1e9"], ["road harmonics", INT32]),
    (["simulate", "--method", "spectral", "--dt", "1e-300"], ["road samples", "8.33e+300"]),
]


@pytest.mark.parametrize("argv, words", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_impossible_sizes_are_refused_in_one_line(argv, words, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(limits, "memory_limit", lambda: 16 * 1024**3)  # any machine: 16 GiB
    monkeypatch.chdir(tmp_path)
    out = ["--out", "out"] if argv[0] in ("simulate", "sweep", "optimize", "reproduce") else []
    assert_refused([*argv, *out, "--quiet"], capsys, *words)
    assert list(tmp_path.iterdir()) == [], "nothing may be written"


def test_memory_limit_follows_the_machine(tmp_path, monkeypatch, capsys):
    # A 1 MiB machine cannot hold a table of 10,000 rows; the machine this runs on can.
    monkeypatch.setattr(limits, "memory_limit", lambda: 2**20)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["simulate", "--length", "20", "--seeds", "10000", "--quiet"]) == 2
    line = capsys.readouterr().err.strip()
    assert "a table of 10,000 rows" in line and "this machine's 1.0 MiB" in line, line


# ---------------------------------------------------------------------------------------------
# The functions themselves
# ---------------------------------------------------------------------------------------------


def test_memory_limit_is_the_physical_memory_or_less():
    import os

    physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert 0 < limits.memory_limit() <= physical


def test_check_simulation_accepts_the_paper_and_names_what_is_past():
    limits.check_simulation(Scenario(), 32, 100_000)
    with pytest.raises(ValueError, match=r"road samples .* = 8,333,333,333: more than the limit"):
        limits.check_simulation(Scenario(dt=1e-9), 1, 1)
    with pytest.raises(ValueError, match="seeds × designs = 100,000 × 100,000"):
        limits.check_simulation(Scenario(), 100_000, 100_000)


def test_check_simulation_counts_the_roads_held_at_once(monkeypatch):
    monkeypatch.setattr(limits, "memory_limit", lambda: 10**9)
    long_road = Scenario(road=RoadSpec(length=3e5))  # 10⁷ samples: 160 MB a road
    limits.check_simulation(long_road, 1000, 1)  # two at a time
    with pytest.raises(ValueError, match="10 road"):
        limits.check_simulation(long_road, 1000, 1, roads_at_once=10)


def test_invalid_values_are_left_to_the_validators():
    # Sizes of values that are wrong one by one are not this module's to judge.
    for scenario in (Scenario(dt=-1.0), Scenario(speed=float("nan")),
                     Scenario(road=RoadSpec(length=0.0))):
        limits.check_simulation(scenario, 1, 1)


def test_check_count_and_check_memory_messages(monkeypatch):
    with pytest.raises(ValueError, match=r"^x = 3: more than the limit 2; hint$"):
        limits.check_count("x", 3, limit=2, hint="hint")
    with pytest.raises(ValueError, match="nan: more than"):
        limits.check_count("x", float("nan"))
    monkeypatch.setattr(limits, "memory_limit", lambda: 2 * 1024**3)
    with pytest.raises(ValueError, match=r"^t: needs 3.0 GiB of memory, more than this "
                                         r"machine's 2.0 GiB$"):
        limits.check_memory("t", 3 * 1024**3)
    limits.check_memory("t", 2 * 1024**3)


def test_seed_range():
    limits.check_seed_range(0, 2**32)
    limits.check_seed_range(2**32 - 1, 1)
    with pytest.raises(ValueError, match="last road seed"):
        limits.check_seed_range(1, 2**32)


def test_sweep_api_refuses_before_allocating():
    from qcm_jax import sweep

    grid = SimpleNamespace(fn=[1.0] * 100_000, xi=[0.2] * 100_000)
    with pytest.raises(ValueError, match="per-seed results of 10,000,000,000"):
        sweep.run_sweep(Scenario(), grid.fn, grid.xi, [0])
    with pytest.raises(ValueError, match="road samples"):
        sweep.run_sweep(Scenario(), [1.0], [0.2], [0], speeds=[30.0, 1e-6])


def test_spectral_method_samples_no_road(tmp_path, monkeypatch, capsys):
    # 8.3·10⁹ time steps would be past int32, but the spectral method takes no step.
    monkeypatch.chdir(tmp_path)
    assert cli.main(["simulate", "--method", "spectral", "--dt", "1e-9", "--json"]) == 0
    assert '"status": "ok"' in capsys.readouterr().out
